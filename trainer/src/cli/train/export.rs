//! `sfcomp export`: a run's checkpoint (or its best.sfc, or a blob file) as
//! the core's blob, or as a flash image for a board's slot.

use super::Res;
use crate::cli::error::CliError;
use crate::config;
use crate::model_io::flash;
use crate::model_io::output::refuse_overwrite;
use crate::running::checkpoint;
use crate::running::train;
use clap::{Args, ValueEnum};
use sfcomp_core::slot::{Board, SlotId};
use std::path::{Path, PathBuf};

/// What `sfcomp export` writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Format {
    /// The blob itself (what `sfcomp act`, firmware-sim and `include_bytes!` read).
    Sfc,
    /// The slot image: the 64-byte slot header (generation, length, CRC), then the blob; flash it at the slot's address.
    Bin,
    /// The slot image as Intel HEX at the slot's address on `--board` (probe-rs, OpenOCD, STM32CubeProgrammer).
    Ihex,
}

/// A board's flash slot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum SlotArg {
    /// Slot A.
    A,
    /// Slot B.
    B,
}

/// A board the firmware is built for (its slot addresses).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum BoardArg {
    /// Arm MPS2 with AN386 (QEMU's mps2-an386): slots at 0x00060000 and 0x000a0000.
    #[value(name = "mps2-an386")]
    Mps2An386,
    /// Netduino Plus 2, STM32F405 (QEMU's netduinoplus2; the Crazyflie 2.x MCU): slots at 0x08060000 and 0x080a0000.
    #[value(name = "netduinoplus2")]
    Netduinoplus2,
}

impl BoardArg {
    fn board(self) -> Board {
        match self {
            BoardArg::Mps2An386 => Board::MPS2_AN386,
            BoardArg::Netduinoplus2 => Board::NETDUINOPLUS2,
        }
    }
}

/// Arguments of `sfcomp export`.
#[derive(Debug, Args)]
#[command(group = clap::ArgGroup::new("source").required(true).args(["run", "blob"]))]
pub struct ExportArgs {
    /// Run folder (as written by `sfcomp train`).
    #[arg(long)]
    pub run: Option<PathBuf>,
    /// A blob file to write as a flash image (with --format bin or ihex), instead of a run's networks.
    #[arg(long, conflicts_with = "best")]
    pub blob: Option<PathBuf>,
    /// File to write (`-`: standard output) [default: model.sfc, model-slot-a.bin, model-slot-a.hex, after --format and --slot].
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    /// Write the networks of the run's best evaluation (its best.sfc) instead of the latest checkpoint.
    #[arg(long)]
    pub best: bool,
    /// What to write.
    #[arg(long, value_enum, default_value_t = Format::Sfc)]
    pub format: Format,
    /// The slot the image is for (bin, ihex) [default: a].
    #[arg(long, value_enum)]
    pub slot: Option<SlotArg>,
    /// The board: its slot's address (needed for ihex) and size (checked for bin and ihex).
    #[arg(long, value_enum)]
    pub board: Option<BoardArg>,
    /// Generation number in the slot header (bin, ihex; required): at boot the board flies the valid slot with the higher one.
    #[arg(long)]
    pub generation: Option<u32>,
}

/// The flash-image choices of a `--format bin|ihex` export, checked.
struct Target {
    slot: SlotId,
    board: Option<Board>,
    generation: u32,
}

fn target(args: &ExportArgs) -> Result<Option<Target>, CliError> {
    let bad = |m: &str| Err(CliError::ExportFlags(m.into()));
    if args.format == Format::Sfc {
        if args.slot.is_some() || args.board.is_some() || args.generation.is_some() {
            return bad("--slot, --board and --generation describe a flash image: use them with --format bin or ihex (--format sfc writes the plain blob)");
        }
        if args.blob.is_some() {
            return bad("--blob with --format sfc would copy the file: give --format bin or ihex");
        }
        return Ok(None);
    }
    let Some(generation) = args.generation else {
        return bad("--format bin and ihex need --generation N: the board flies the valid slot with the higher generation, so give the new model a higher one than the slot it replaces");
    };
    if args.format == Format::Ihex && args.board.is_none() {
        return bad("--format ihex needs --board (mps2-an386 or netduinoplus2): Intel HEX holds absolute addresses");
    }
    let slot = match args.slot {
        Some(SlotArg::B) => SlotId::B,
        Some(SlotArg::A) | None => SlotId::A,
    };
    Ok(Some(Target {
        slot,
        board: args.board.map(BoardArg::board),
        generation,
    }))
}

fn default_output(args: &ExportArgs) -> PathBuf {
    let slot = match args.slot {
        Some(SlotArg::B) => "b",
        _ => "a",
    };
    PathBuf::from(match args.format {
        Format::Sfc => "model.sfc".to_string(),
        Format::Bin => format!("model-slot-{slot}.bin"),
        Format::Ihex => format!("model-slot-{slot}.hex"),
    })
}

/// `sfcomp export`: the latest checkpoint's networks (or the run's best, or a
/// blob file) as the core's blob, or as a slot image (bin, Intel HEX).
///
/// # Errors
/// Conflicting flags, an unreadable run folder or blob, a blob the loader
/// refuses, a blob too large for the slot, or an unwritable output.
pub fn run_export(args: &ExportArgs) -> Res {
    let target = target(args)?;
    let binary = match args.format {
        Format::Sfc => Some("a blob"),
        Format::Bin => Some("a slot image"),
        Format::Ihex => None,
    };
    let output = match &args.output {
        Some(o) => {
            crate::model_io::output::refuse_binary_on_terminal(o, binary)?;
            o.clone()
        }
        None => default_output(args),
    };
    let (blob, what) = match (&args.blob, &args.run) {
        (Some(path), _) => {
            let what = format!("the blob {}", path.display());
            refuse_overwrite(&output, &[(path.clone(), what)], &[])?;
            let bytes = crate::input::read_file(path, crate::input::BLOB_BYTES)
                .map_err(|e| CliError::Read(path.clone(), e))?;
            // The loader's checks here, not on the board.
            let owned = sfcomp_core::blob::OwnedBlob::parse(&bytes)
                .map_err(|e| CliError::BadBlob(path.clone(), e))?;
            let h = owned.blob().header().clone();
            let what = format!(
                "{} on {}/{}",
                h.kind.name(),
                h.env.name(),
                h.features.name()
            );
            (bytes, what)
        }
        (None, Some(run)) => run_blob(args, run, &output)?,
        (None, None) => {
            return Err(CliError::ExportFlags("give --run DIR or --blob FILE".into()).into())
        }
    };
    let Some(t) = target else {
        checkpoint::write_output(&output, &blob)?;
        let said = format!(
            "wrote {} ({} bytes, {what})",
            crate::model_io::output::shown(&output),
            blob.len()
        );
        report_written(&output, &said);
        return Ok(());
    };
    // Without --board (bin only) the size is checked against the STM32F405's
    // slot (every board's slots have its size: tested in the core).
    let board = t.board.unwrap_or(Board::NETDUINOPLUS2);
    let image = flash::slot_image(&blob, t.generation, board, t.slot)?;
    let region = board.slot(t.slot);
    let (bytes, kind) = match args.format {
        Format::Ihex => (
            flash::intel_hex(&image, region.start)?.into_bytes(),
            "Intel HEX",
        ),
        _ => (image.clone(), "slot image"),
    };
    checkpoint::write_output(&output, &bytes)?;
    let at = match t.board {
        Some(b) => format!(
            "slot {} of {} at {:#010x}",
            t.slot.name(),
            b.name,
            region.start
        ),
        None => format!("slot {}", t.slot.name()),
    };
    let said = format!(
        "wrote {} ({kind}, {at}, generation {}: {} bytes = 64-byte slot header + {} bytes of blob, {what}; {} of the slot's {} bytes free)",
        crate::model_io::output::shown(&output),
        t.generation,
        image.len(),
        blob.len(),
        region.len as usize - image.len(),
        region.len,
    );
    report_written(&output, &said);
    Ok(())
}

/// The "wrote ..." line of an output: on stdout, or on stderr when the output
/// is stdout itself (it would be part of the data).
fn report_written(output: &Path, said: &str) {
    if crate::model_io::output::is_stdout(output) {
        crate::errln!("{said}");
    } else {
        crate::outln!("{said}");
    }
}

/// The files of a run folder that `export --run` must not write over: the
/// ones it reads (config.toml, the checkpoint, best.sfc), and every other
/// file there (metrics.jsonl, model.sfc), which `eval` and `train --resume`
/// read in turn. Named even before they exist, as a run writes them later.
fn run_files(run: &Path) -> Vec<(PathBuf, String)> {
    let mut names: Vec<std::ffi::OsString> =
        ["config.toml", "metrics.jsonl", "model.sfc", "best.sfc"]
            .map(Into::into)
            .into();
    let present: Vec<_> = std::fs::read_dir(run)
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| e.file_type().is_ok_and(|t| !t.is_dir()))
        .map(|e| e.file_name())
        .filter(|n| !names.contains(n))
        .collect();
    names.extend(present);
    names
        .into_iter()
        .map(|n| {
            let what = format!("the run's {}", n.to_string_lossy());
            (run.join(n), what)
        })
        .collect()
}

/// The blob of a run: its latest checkpoint's networks, or its best.sfc.
fn run_blob(
    args: &ExportArgs,
    run: &Path,
    output: &Path,
) -> Result<(Vec<u8>, String), Box<dyn std::error::Error>> {
    refuse_overwrite(
        output,
        &run_files(run),
        &[(checkpoint::dir(run), "the run's checkpoint".into())],
    )?;
    let cfg = config::load(&run.join("config.toml"))?;
    let blob = if args.best {
        // Refuse a damaged or foreign file here rather than on the robot, and a
        // config.toml that is not the run's (the blob's tasks come from it), as
        // `eval --best` does.
        train::check_run_config(&cfg, run)?;
        train::best_of_run(&cfg, run)?
    } else {
        train::export_run(&cfg, run)?
    };
    let what = format!(
        "{} {} on {}/{}",
        train::model_kind(cfg.agent).name(),
        cfg.agent,
        cfg.env,
        cfg.features
    );
    Ok((blob, what))
}
