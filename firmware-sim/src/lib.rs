//! # sfcomp-firmware-sim
//!
//! The host-side stand-in for the firmware: flies an exported blob in a
//! fixed-rate control loop (sense -> observe -> compose -> actuate) against the
//! core's robot model, with on-board task switching, a task schedule, timing,
//! deadline accounting and fault injection. See `docs/firmware-sim.md`.
//!
//! Two halves, kept apart on purpose:
//! - [`onboard`] and [`slots`]: what runs on the robot (the controller, and
//!   the choice of the model from the board's two flash slots). `core` and
//!   `sfcomp-core` only, no allocation; without the default `host` feature
//!   this crate is these modules alone, built `#![no_std]`.
//! - the host (feature `host`): [`sim`] (the plant loop, timing), [`faults`]
//!   (sensor/actuator fault injection), [`schedule`] (TOML task schedules),
//!   [`tasks`] (`--task` strings), [`report`] (text and JSON), [`trace`] (CSV),
//!   [`input`] (input files read with a size limit),
//!   [`cli`] (the `sfcomp-firmware-sim` command).
#![cfg_attr(not(feature = "host"), no_std)]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod onboard;
pub mod slots;

#[cfg(feature = "host")]
pub mod cli;
#[cfg(feature = "host")]
pub mod faults;
#[cfg(feature = "host")]
pub mod input;
#[cfg(feature = "host")]
pub mod report;
#[cfg(feature = "host")]
pub mod schedule;
#[cfg(all(feature = "host", unix))]
pub mod signals;
#[cfg(feature = "host")]
pub mod sim;
#[cfg(feature = "host")]
pub mod tasks;
#[cfg(feature = "host")]
pub mod trace;
