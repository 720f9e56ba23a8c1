//! sfcomp on a Cortex-M4F. The weight blobs are not part of the image: they
//! live in the board's two flash slots (sfcomp-core's `slot` module; the board
//! is chosen at build time with `SFCOMP_M4_BOARD`, default `mps2-an386`, and
//! memory.x is written from the core's board table). At boot both slots are
//! validated, the valid one with the higher generation is flown (every
//! composition rule against the core's plant models, see `scenario.rs`), and
//! the choice and its reason are reported over semihosting. Exit status: 0
//! when a model was flown, 1 in safe mode (no valid slot) or on an error,
//! after printing it.
//!
//! Measurement hooks:
//! - `sfcomp_mark_begin` / `sfcomp_mark_end` bracket every measured region.
//!   They do nothing but exist as separate functions, so a QEMU TCG plugin
//!   (`plugin/insn_count.c`) counts the instructions executed between their
//!   entries.
//! - The free RAM between the end of `.bss` and the stack pointer is painted
//!   before each rule and scanned afterwards for the deepest stack word used.
#![no_std]
#![no_main]

mod scenario;

use core::fmt::{self, Write};
use core::ptr::{addr_of, read_volatile, write_volatile};

use cortex_m_rt::{entry, exception, ExceptionFrame};
use cortex_m_semihosting::{debug, hio};

use sfcomp_core::slot::{Board, Region, SlotId};

// `pub const BOARD: Board`, written by build.rs for SFCOMP_M4_BOARD.
include!(concat!(env!("OUT_DIR"), "/board.rs"));

/// A slot's partition, as bytes.
fn slot(id: SlotId) -> &'static [u8] {
    let Region { start, len } = BOARD.slot(id);
    // SAFETY: the slots are flash partitions of this board (the core's board
    // table, from which build.rs wrote memory.x, so no section of the image
    // overlaps them); flash is mapped, readable and never written while the
    // firmware runs, so a shared 'static view is sound.
    unsafe { core::slice::from_raw_parts(start as usize as *const u8, len as usize) }
}

/// Entry of a measured region. `nop` is an instruction with side effects as far
/// as the compiler knows, so neither the call nor the function goes away, and
/// the two markers never get folded into one.
#[no_mangle]
#[inline(never)]
pub extern "C" fn sfcomp_mark_begin() {
    cortex_m::asm::nop();
}

/// End of a measured region (see [`sfcomp_mark_begin`]).
#[no_mangle]
#[inline(never)]
pub extern "C" fn sfcomp_mark_end() {
    cortex_m::asm::nop();
    cortex_m::asm::nop();
}

const PAINT: u32 = 0x5FC0_57AC;

extern "C" {
    /// cortex-m-rt: first byte after `.bss`/`.uninit` (start of the unused RAM).
    static __sheap: u32;
    /// cortex-m-rt: initial stack pointer (end of RAM).
    static _stack_start: u32;
}

fn ram_free_start() -> usize {
    addr_of!(__sheap) as usize
}

fn stack_top() -> usize {
    addr_of!(_stack_start) as usize
}

struct M4Probe;

impl scenario::Probe for M4Probe {
    #[inline(always)]
    fn begin(&mut self) {
        sfcomp_mark_begin();
    }

    #[inline(always)]
    fn end(&mut self) {
        sfcomp_mark_end();
    }

    #[inline(never)]
    fn stack_reset(&mut self) {
        // Paint from the end of the statics up to well below this frame.
        let hi = cortex_m::register::msp::read() as usize - 256;
        let mut p = ram_free_start();
        while p < hi {
            // SAFETY: [__sheap, sp - 256) is RAM nobody uses (no heap in this
            // image; the live stack is above sp).
            unsafe { write_volatile(p as *mut u32, PAINT) };
            p += 4;
        }
    }

    #[inline(never)]
    fn stack_peak(&mut self) -> Option<usize> {
        let top = stack_top();
        let mut p = ram_free_start();
        // SAFETY: reads of RAM inside [__sheap, _stack_start), word-aligned.
        while p < top && unsafe { read_volatile(p as *const u32) } == PAINT {
            p += 4;
        }
        Some(top - p)
    }
}

/// Semihosting output, one SYS_WRITE per line (a trap per `write_str` would be
/// much slower under QEMU and on a debug probe alike).
struct LineOut {
    host: Option<hio::HostStream>,
    buf: [u8; 256],
    len: usize,
}

impl LineOut {
    fn new(host: Result<hio::HostStream, ()>) -> Self {
        Self {
            host: host.ok(),
            buf: [0; 256],
            len: 0,
        }
    }

    fn flush(&mut self) -> fmt::Result {
        if let Some(h) = self.host.as_mut() {
            h.write_all(&self.buf[..self.len]).map_err(|_| fmt::Error)?;
        }
        self.len = 0;
        Ok(())
    }
}

impl Write for LineOut {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        for &b in s.as_bytes() {
            if self.len == self.buf.len() {
                self.flush()?;
            }
            self.buf[self.len] = b;
            self.len += 1;
            if b == b'\n' {
                self.flush()?;
            }
        }
        Ok(())
    }
}

fn fail(msg: fmt::Arguments<'_>) -> ! {
    let mut err = LineOut::new(hio::hstderr());
    let _ = err.write_fmt(msg);
    let _ = err.flush();
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::nop();
    }
}

#[entry]
fn main() -> ! {
    let mut out = LineOut::new(hio::hstdout());
    let _ = writeln!(
        out,
        "I sfcomp-cortex-m4: thumbv7em-none-eabihf, sfcomp-core with default features, board {}",
        BOARD.name
    );
    let _ = writeln!(
        out,
        "I board {}: firmware region {:#010x} {} bytes, RAM {:#010x} {} bytes",
        BOARD.name, BOARD.firmware.start, BOARD.firmware.len, BOARD.ram.start, BOARD.ram.len
    );
    for id in SlotId::ALL {
        let r = BOARD.slot(id);
        let _ = writeln!(out, "I slot {} at {:#010x}, {} bytes", id.name(), r.start, r.len);
    }
    let slots = scenario::Slots {
        a: slot(SlotId::A),
        b: slot(SlotId::B),
    };
    let result = scenario::run(&mut out, &mut M4Probe, slots, scenario::DEFAULT_STEPS);
    let _ = out.flush();
    let status = match result {
        Ok(scenario::Outcome::Flown) => debug::EXIT_SUCCESS,
        Ok(scenario::Outcome::SafeMode) => debug::EXIT_FAILURE,
        Err(e) => fail(format_args!("error: {e}\n")),
    };
    debug::exit(status);
    loop {
        cortex_m::asm::nop();
    }
}

#[exception]
unsafe fn HardFault(ef: &ExceptionFrame) -> ! {
    fail(format_args!("hard fault at pc {:#010x}\n", ef.pc()))
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo<'_>) -> ! {
    fail(format_args!("panic: {info}\n"))
}
