//! Where a robot and its goal are, for drawing, and moving the goal by a click.

use sfcomp_core::env::Pointmass;
use sfcomp_core::Pointer2d;

/// Values per robot in [`Pose::pose`]: `x, y, z, yaw, goal_x, goal_y, goal_z, goal_yaw`.
pub const POSE: usize = 8;

/// A robot the viewer can draw (world frame, metres and radians).
pub trait Pose {
    /// `x, y, z, yaw, goal_x, goal_y, goal_z, goal_yaw` (0 where the robot has none).
    fn pose(&self) -> [f32; POSE];
    /// Moves the goal to `(x, y)` in the plane (a 3-D goal keeps its height).
    fn set_goal(&mut self, x: f32, y: f32);
}

impl<const D: usize> Pose for Pointmass<D> {
    fn pose(&self) -> [f32; POSE] {
        let at = |v: &[f32; D], k: usize| v.get(k).copied().unwrap_or(0.0);
        let (p, g) = (&self.pos, &self.goal_pos);
        [
            at(p, 0),
            at(p, 1),
            at(p, 2),
            0.0,
            at(g, 0),
            at(g, 1),
            at(g, 2),
            0.0,
        ]
    }

    fn set_goal(&mut self, x: f32, y: f32) {
        for (g, v) in self.goal_pos.iter_mut().zip([x, y]) {
            *g = v;
        }
    }
}

impl Pose for Pointer2d {
    fn pose(&self) -> [f32; POSE] {
        let (p, g) = (self.pos, self.goal_pos);
        [p[0], p[1], 0.0, self.yaw, g[0], g[1], 0.0, self.goal_yaw]
    }

    fn set_goal(&mut self, x: f32, y: f32) {
        self.goal_pos = [x, y];
    }
}
