//! The functions the page calls, over one scene per page.
//!
//! Data crosses as bytes and floats in the module's memory: the page asks for
//! an input buffer (`sfc_input`, `sfc_floats`), writes into it, then calls the
//! function that reads it; results are read the same way (`sfc_text_*`,
//! `sfc_frame*`). Every function returns 0 on success and -1 on a refusal,
//! whose message `sfc_text_*` then holds. Nothing here panics on what the
//! page sends.
//!
//! `unsafe_code` is allowed in this module for one reason: `#[no_mangle]`,
//! which the lint counts as unsafe because two exported symbols of one name
//! would clash at link time. The names here are prefixed `sfc_` and exported
//! from this one module, so no clash can arise; no other unsafe operation
//! is written here (pointers are only handed out, never dereferenced).
#![allow(unsafe_code)]

use std::cell::RefCell;

use crate::{Scene, ViewerError};

/// Largest blob or name the page may send (the largest model is about 1 MB).
const MAX_INPUT: usize = 16 << 20;

#[derive(Default)]
struct App {
    scene: Option<Scene>,
    bytes: Vec<u8>,
    floats: Vec<f32>,
    text: String,
}

thread_local! {
    static APP: RefCell<App> = RefCell::new(App::default());
}

fn with_app<T>(f: impl FnOnce(&mut App) -> T) -> T {
    APP.with(|app| f(&mut app.borrow_mut()))
}

/// 0, or -1 with the message kept for `sfc_text_*`.
fn status(app: &mut App, r: Result<(), ViewerError>) -> i32 {
    match r {
        Ok(()) => 0,
        Err(e) => {
            app.text = e.to_string();
            -1
        }
    }
}

fn scene_do(f: impl FnOnce(&mut Scene) -> Result<(), ViewerError>) -> i32 {
    with_app(|app| {
        let r = match app.scene.as_mut() {
            Some(s) => f(s),
            None => Err(ViewerError::NoModel),
        };
        status(app, r)
    })
}

/// A byte buffer of `len` bytes for the page to fill (a blob, a rule name);
/// null if `len` is over 16 MiB.
#[no_mangle]
pub extern "C" fn sfc_input(len: usize) -> *mut u8 {
    with_app(|app| {
        if len > MAX_INPUT {
            app.text = format!("input of {len} bytes is over the limit of {MAX_INPUT}");
            return core::ptr::null_mut();
        }
        app.bytes.clear();
        app.bytes.resize(len, 0);
        app.bytes.as_mut_ptr()
    })
}

/// A float buffer of `len` values for the page to fill (task weights); null
/// if `len` is over 4 Mi values.
#[no_mangle]
pub extern "C" fn sfc_floats(len: usize) -> *mut f32 {
    with_app(|app| {
        if len > MAX_INPUT / 4 {
            app.text = format!(
                "input of {len} values is over the limit of {}",
                MAX_INPUT / 4
            );
            return core::ptr::null_mut();
        }
        app.floats.clear();
        app.floats.resize(len, 0.0);
        app.floats.as_mut_ptr()
    })
}

/// Loads the blob in the input buffer's first `len` bytes. On a refusal the
/// scene flown so far (if any) stays.
#[no_mangle]
pub extern "C" fn sfc_load(len: usize) -> i32 {
    with_app(|app| {
        let r = match app.bytes.get(..len) {
            Some(b) => Scene::load(b).map(|s| app.scene = Some(s)),
            None => Err(ViewerError::Request(format!(
                "asked to load {len} bytes, the input holds {}",
                app.bytes.len()
            ))),
        };
        status(app, r)
    })
}

/// The scene's blob description as JSON, into the text buffer.
#[no_mangle]
pub extern "C" fn sfc_info() -> i32 {
    with_app(|app| {
        let r = match &app.scene {
            Some(s) => serde_json::to_string(&s.info())
                .map(|json| app.text = json)
                .map_err(|e| ViewerError::Request(e.to_string())),
            None => Err(ViewerError::NoModel),
        };
        status(app, r)
    })
}

/// The text buffer: the last refusal's message, or `sfc_info`'s JSON.
#[no_mangle]
pub extern "C" fn sfc_text_ptr() -> *const u8 {
    with_app(|app| app.text.as_ptr())
}

/// Its length in bytes (UTF-8).
#[no_mangle]
pub extern "C" fn sfc_text_len() -> usize {
    with_app(|app| app.text.len())
}

/// The rule named by the input buffer's first `len` bytes.
#[no_mangle]
pub extern "C" fn sfc_set_rule(len: usize) -> i32 {
    let name = with_app(|app| {
        app.bytes
            .get(..len)
            .and_then(|b| std::str::from_utf8(b).ok())
            .map(str::to_owned)
    });
    match name {
        Some(n) => scene_do(|s| s.set_rule(&n)),
        None => with_app(|app| {
            status(
                app,
                Err(ViewerError::Request(
                    "the rule name is not UTF-8 text".into(),
                )),
            )
        }),
    }
}

/// Sampled actions (`explore` not 0) or deterministic ones.
#[no_mangle]
pub extern "C" fn sfc_set_explore(explore: i32) -> i32 {
    scene_do(|s| {
        s.set_explore(explore != 0);
        Ok(())
    })
}

/// The task weights in the float buffer's first `len` values.
#[no_mangle]
pub extern "C" fn sfc_set_weights(len: usize) -> i32 {
    let w = with_app(|app| app.floats.get(..len).map(<[f32]>::to_vec));
    match w {
        Some(w) => scene_do(|s| s.set_weights(&w)),
        None => scene_do(|_| {
            Err(ViewerError::Request(format!(
                "asked for {len} weights beyond the float buffer"
            )))
        }),
    }
}

/// The blob's mixture task.
#[no_mangle]
pub extern "C" fn sfc_set_mixture() -> i32 {
    scene_do(Scene::set_mixture)
}

/// `n` robots, freshly reset.
#[no_mangle]
pub extern "C" fn sfc_set_robots(n: usize) -> i32 {
    scene_do(|s| s.set_robots(n))
}

/// Number of robots (0 without a scene).
#[no_mangle]
pub extern "C" fn sfc_robots() -> usize {
    with_app(|app| app.scene.as_ref().map_or(0, Scene::robots))
}

/// Every robot reset from `seed`.
#[no_mangle]
pub extern "C" fn sfc_reset(seed: u32) -> i32 {
    scene_do(|s| {
        s.reset(u64::from(seed));
        Ok(())
    })
}

/// Every robot's goal to `(x, y)`.
#[no_mangle]
pub extern "C" fn sfc_set_goal(x: f32, y: f32) -> i32 {
    scene_do(|s| s.set_goal(x, y))
}

/// `k` control steps; stops at the first refusal.
#[no_mangle]
pub extern "C" fn sfc_step(k: u32) -> i32 {
    scene_do(|s| (0..k).try_for_each(|_| s.step()))
}

/// One of the last step's arrays (0 pose, 1 action, 2 candidates, 3 kappa,
/// 4 chosen, 5 weights, 6 return, 7 steps); null for another number.
#[no_mangle]
pub extern "C" fn sfc_frame(which: u32) -> *const f32 {
    with_app(|app| {
        app.scene
            .as_ref()
            .and_then(|s| array(s, which))
            .map_or(core::ptr::null(), <[f32]>::as_ptr)
    })
}

/// Its length in values.
#[no_mangle]
pub extern "C" fn sfc_frame_len(which: u32) -> usize {
    with_app(|app| {
        app.scene
            .as_ref()
            .and_then(|s| array(s, which))
            .map_or(0, <[f32]>::len)
    })
}

fn array(s: &Scene, which: u32) -> Option<&[f32]> {
    let f = s.frame();
    Some(match which {
        0 => &f.pose,
        1 => &f.action,
        2 => &f.candidates,
        3 => &f.kappa,
        4 => &f.chosen,
        5 => &f.weights,
        6 => &f.ret,
        7 => &f.steps,
        _ => return None,
    })
}
