//! The boards sfcomp's firmware is built for, and where their slots lie. The
//! firmware's linker script (memory.x, written by its build script from this
//! table), the firmware's slot reader and the exporter's `--board` all read
//! these numbers, so they cannot disagree.

use super::SlotId;

/// A range of the address space.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Region {
    /// First address.
    pub start: u32,
    /// Length in bytes.
    pub len: u32,
}

impl Region {
    /// One past the last address.
    pub const fn end(self) -> u32 {
        self.start + self.len
    }
}

/// A board: its memories and the partition of its flash.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Board {
    /// The name of the board (QEMU's machine name).
    pub name: &'static str,
    /// What it is, for people.
    pub description: &'static str,
    /// The firmware's code and constants (memory.x `FLASH`).
    pub firmware: Region,
    /// Slot A.
    pub slot_a: Region,
    /// Slot B.
    pub slot_b: Region,
    /// The whole flash (code memory), for the margins.
    pub flash: Region,
    /// RAM for data, bss and the stack (memory.x `RAM`).
    pub ram: Region,
}

impl Board {
    /// Arm's MPS2 FPGA board with the AN386 image (Cortex-M4F): 4 MiB of code
    /// memory at 0, 4 MiB of SRAM. The same partition as the STM32F405's,
    /// shifted to address 0, so one build behaves alike on both.
    pub const MPS2_AN386: Board = Board {
        name: "mps2-an386",
        description: "Arm MPS2 with AN386 (Cortex-M4F, 4 MiB code memory, 4 MiB SRAM)",
        firmware: Region {
            start: 0x0000_0000,
            len: 384 * 1024,
        },
        slot_a: Region {
            start: 0x0006_0000,
            len: 256 * 1024,
        },
        slot_b: Region {
            start: 0x000a_0000,
            len: 256 * 1024,
        },
        flash: Region {
            start: 0x0000_0000,
            len: 4 * 1024 * 1024,
        },
        ram: Region {
            start: 0x2000_0000,
            len: 4 * 1024 * 1024,
        },
    };

    /// Netduino Plus 2: an STM32F405RG (Cortex-M4F at 168 MHz, 1 MiB flash,
    /// 192 KiB RAM), the MCU of the Crazyflie 2.x. Flash sectors: four of
    /// 16 KiB, one of 64 KiB, seven of 128 KiB. Firmware: sectors 0-6
    /// (384 KiB); slot A: sectors 7-8, slot B: sectors 9-10 (256 KiB each, so
    /// each slot is erased on its own); sector 11 is free. RAM: the 128 KiB
    /// main SRAM (the 64 KiB CCM RAM is left unused).
    pub const NETDUINOPLUS2: Board = Board {
        name: "netduinoplus2",
        description: "Netduino Plus 2, STM32F405 (Cortex-M4F 168 MHz, 1 MiB flash, 192 KiB RAM; the Crazyflie 2.x MCU)",
        firmware: Region { start: 0x0800_0000, len: 384 * 1024 },
        slot_a: Region { start: 0x0806_0000, len: 256 * 1024 },
        slot_b: Region { start: 0x080a_0000, len: 256 * 1024 },
        flash: Region { start: 0x0800_0000, len: 1024 * 1024 },
        ram: Region { start: 0x2000_0000, len: 128 * 1024 },
    };

    /// Every board.
    pub const ALL: [Board; 2] = [Board::MPS2_AN386, Board::NETDUINOPLUS2];

    /// The board called `name`.
    pub fn by_name(name: &str) -> Option<Board> {
        Board::ALL.into_iter().find(|b| b.name == name)
    }

    /// Where `slot` lies.
    pub const fn slot(&self, slot: SlotId) -> Region {
        match slot {
            SlotId::A => self.slot_a,
            SlotId::B => self.slot_b,
        }
    }
}
