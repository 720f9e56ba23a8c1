//! Model I/O: candle networks to blobs, blobs to flash images, PyTorch weights to blobs, and
//! `sfcomp act` (a blob evaluated on given observations).

pub mod act;
pub mod export;
pub mod flash;
pub mod import;
pub mod output;
