//! Fault injection on the sensor and actuator path (host side; the on-board
//! code only sees the corrupted readings and never knows which fault fired).
//!
//! | spec | effect | counted as |
//! | --- | --- | --- |
//! | `sensor-nan[@P]` | each reading component is NaN with probability `P` (default 0.01) | ticks with at least one NaN injected |
//! | `sensor-dropout[@P]` | with probability `P` (default 0.1) a tick gets no new reading: the last delivered one is repeated (stale) | stale ticks |
//! | `sensor-stuck@T` | from `T` s after each episode start the reading is frozen at its value then | ticks with a frozen reading |
//! | `noise=STD` | Gaussian noise of std `STD` added to every reading component | noisy ticks |
//! | `saturate=LIMIT` | actuator limit: every command component clamped to `[-LIMIT, LIMIT]` | ticks where the clamp changed the command |
//! | `blob-bitflip=N` | bit `N` of the blob file (byte `N / 8`, bit `N % 8`, LSB first) is flipped before loading: the loader must refuse it | (the run is refused) |
//!
//! Order on the sensor path: stuck, dropout, noise, NaN. Each kind may be given once.

use std::fmt::Write as _;

use sfcomp_core::rng::{normal, unit, DefaultRng};

/// Default probability of `sensor-nan`.
pub const DEFAULT_NAN_P: f32 = 0.01;
/// Default probability of `sensor-dropout`.
pub const DEFAULT_DROPOUT_P: f32 = 0.1;

/// The kinds of fault, in report order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum FaultKind {
    /// NaN readings.
    SensorNan,
    /// Stale readings.
    SensorDropout,
    /// Frozen readings.
    SensorStuck,
    /// Gaussian reading noise.
    Noise,
    /// Actuator limit.
    Saturate,
    /// Corrupted blob.
    BlobBitflip,
}

impl FaultKind {
    /// Every kind.
    pub const ALL: [FaultKind; 6] = [
        FaultKind::SensorNan,
        FaultKind::SensorDropout,
        FaultKind::SensorStuck,
        FaultKind::Noise,
        FaultKind::Saturate,
        FaultKind::BlobBitflip,
    ];

    /// The name used on the command line and in reports.
    pub const fn name(self) -> &'static str {
        match self {
            FaultKind::SensorNan => "sensor-nan",
            FaultKind::SensorDropout => "sensor-dropout",
            FaultKind::SensorStuck => "sensor-stuck",
            FaultKind::Noise => "noise",
            FaultKind::Saturate => "saturate",
            FaultKind::BlobBitflip => "blob-bitflip",
        }
    }

    const fn usage(self) -> &'static str {
        match self {
            FaultKind::SensorNan => "sensor-nan[@P] (P in [0, 1], default 0.01)",
            FaultKind::SensorDropout => "sensor-dropout[@P] (P in [0, 1], default 0.1)",
            FaultKind::SensorStuck => "sensor-stuck@T (T >= 0 s after episode start)",
            FaultKind::Noise => "noise=STD (STD >= 0)",
            FaultKind::Saturate => "saturate=LIMIT (LIMIT > 0)",
            FaultKind::BlobBitflip => "blob-bitflip=N (bit index into the blob file)",
        }
    }
}

/// One fault with its parameter.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Fault {
    /// Each reading component NaN with probability `p`.
    SensorNan {
        /// Probability per component and tick.
        p: f32,
    },
    /// A stale reading with probability `p` per tick.
    SensorDropout {
        /// Probability per tick.
        p: f32,
    },
    /// Readings frozen from `at_s` seconds after each episode start.
    SensorStuck {
        /// Seconds after episode start.
        at_s: f64,
    },
    /// Gaussian noise on every reading component.
    Noise {
        /// Standard deviation.
        std: f32,
    },
    /// Command components clamped to `[-limit, limit]`.
    Saturate {
        /// Actuator limit.
        limit: f32,
    },
    /// Flip bit `bit` of the blob before loading.
    BlobBitflip {
        /// Bit index (byte `bit / 8`, bit `bit % 8`).
        bit: u64,
    },
}

fn all_usages() -> String {
    let mut s = String::new();
    for k in FaultKind::ALL {
        let _ = write!(s, "\n  {}", k.usage());
    }
    s
}

fn number<T: std::str::FromStr>(kind: FaultKind, text: &str) -> Result<T, String> {
    text.trim().parse::<T>().map_err(|_| {
        format!(
            "`{text}` is not a valid number for {} (usage: {})",
            kind.name(),
            kind.usage()
        )
    })
}

fn probability(kind: FaultKind, text: Option<&str>, default: f32) -> Result<f32, String> {
    let p = match text {
        None => default,
        Some(t) => {
            let wide = number::<f64>(kind, t)?;
            let p = wide as f32;
            // 1e-50 would be stored, and flown, as 0.
            if wide > 0.0 && p == 0.0 {
                return Err(format!(
                    "{} probability {t} is below the smallest float32 ({:e}); use 0 or a larger rate",
                    kind.name(),
                    f32::from_bits(1)
                ));
            }
            p
        }
    };
    if p.is_finite() && (0.0..=1.0).contains(&p) {
        Ok(p)
    } else {
        Err(format!(
            "{} probability must be in [0, 1], got {p} (usage: {})",
            kind.name(),
            kind.usage()
        ))
    }
}

impl Fault {
    /// Its kind.
    pub const fn kind(&self) -> FaultKind {
        match self {
            Fault::SensorNan { .. } => FaultKind::SensorNan,
            Fault::SensorDropout { .. } => FaultKind::SensorDropout,
            Fault::SensorStuck { .. } => FaultKind::SensorStuck,
            Fault::Noise { .. } => FaultKind::Noise,
            Fault::Saturate { .. } => FaultKind::Saturate,
            Fault::BlobBitflip { .. } => FaultKind::BlobBitflip,
        }
    }

    /// Parses a `--fault` value (see the module docs).
    ///
    /// # Errors
    /// A message naming the problem and the accepted forms.
    pub fn parse(spec: &str) -> Result<Fault, String> {
        let spec = spec.trim();
        let split = spec.find(['@', '=']);
        let (name, sep, arg) = match split {
            Some(i) => (&spec[..i], Some(&spec[i..i + 1]), Some(&spec[i + 1..])),
            None => (spec, None, None),
        };
        let kind = FaultKind::ALL
            .into_iter()
            .find(|k| k.name() == name)
            .ok_or_else(|| {
                format!(
                    "unknown fault `{spec}`; the fault kinds are:{}",
                    all_usages()
                )
            })?;
        let want = match kind {
            FaultKind::SensorNan | FaultKind::SensorDropout | FaultKind::SensorStuck => "@",
            _ => "=",
        };
        if let Some(sep) = sep {
            if sep != want {
                return Err(format!(
                    "fault `{spec}`: {} takes `{want}` (usage: {})",
                    kind.name(),
                    kind.usage()
                ));
            }
        }
        let needs_arg = !matches!(kind, FaultKind::SensorNan | FaultKind::SensorDropout);
        if needs_arg && arg.is_none() {
            return Err(format!(
                "fault `{spec}` needs a value (usage: {})",
                kind.usage()
            ));
        }
        if arg.is_some_and(|a| a.trim().is_empty()) {
            return Err(format!(
                "fault `{spec}` has an empty value (usage: {})",
                kind.usage()
            ));
        }
        let arg_s = arg.unwrap_or_default();
        let fault = match kind {
            FaultKind::SensorNan => Fault::SensorNan {
                p: probability(kind, arg, DEFAULT_NAN_P)?,
            },
            FaultKind::SensorDropout => Fault::SensorDropout {
                p: probability(kind, arg, DEFAULT_DROPOUT_P)?,
            },
            FaultKind::SensorStuck => {
                let at_s = number::<f64>(kind, arg_s)?;
                if !(at_s.is_finite() && at_s >= 0.0) {
                    return Err(format!(
                        "sensor-stuck time must be finite and >= 0 s, got {at_s}"
                    ));
                }
                Fault::SensorStuck { at_s }
            }
            FaultKind::Noise => {
                let std = number::<f32>(kind, arg_s)?;
                if !(std.is_finite() && std >= 0.0) {
                    return Err(format!("noise std must be finite and >= 0, got {std}"));
                }
                Fault::Noise { std }
            }
            FaultKind::Saturate => {
                let limit = number::<f32>(kind, arg_s)?;
                if !(limit.is_finite() && limit > 0.0) {
                    return Err(format!(
                        "saturate limit must be finite and > 0, got {limit}"
                    ));
                }
                Fault::Saturate { limit }
            }
            FaultKind::BlobBitflip => Fault::BlobBitflip {
                bit: number::<u64>(kind, arg_s)?,
            },
        };
        Ok(fault)
    }

    /// The canonical spec text (parses back to the same fault).
    pub fn spec(&self) -> String {
        match self {
            Fault::SensorNan { p } => format!("sensor-nan@{}", short(*p)),
            Fault::SensorDropout { p } => format!("sensor-dropout@{}", short(*p)),
            Fault::SensorStuck { at_s } => format!("sensor-stuck@{}", short(*at_s)),
            Fault::Noise { std } => format!("noise={}", short(*std)),
            Fault::Saturate { limit } => format!("saturate={}", short(*limit)),
            Fault::BlobBitflip { bit } => format!("blob-bitflip={bit}"),
        }
    }
}

/// The faults of a run, at most one of each kind.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FaultSet {
    /// `sensor-nan` probability.
    pub sensor_nan: Option<f32>,
    /// `sensor-dropout` probability.
    pub sensor_dropout: Option<f32>,
    /// `sensor-stuck` time (s after episode start).
    pub sensor_stuck: Option<f64>,
    /// `noise` std.
    pub noise: Option<f32>,
    /// `saturate` limit.
    pub saturate: Option<f32>,
    /// `blob-bitflip` bit.
    pub blob_bitflip: Option<u64>,
}

impl FaultSet {
    /// Parses every `--fault` value.
    ///
    /// # Errors
    /// A bad spec, or a kind given twice.
    pub fn parse<T: AsRef<str>>(specs: &[T]) -> Result<Self, String> {
        let mut set = FaultSet::default();
        for spec in specs {
            let fault = Fault::parse(spec.as_ref())?;
            if set.has(fault.kind()) {
                return Err(format!(
                    "fault kind {} given twice (each kind at most once)",
                    fault.kind().name()
                ));
            }
            set.add(fault);
        }
        Ok(set)
    }

    /// Adds (or replaces) a fault.
    pub fn add(&mut self, fault: Fault) {
        match fault {
            Fault::SensorNan { p } => self.sensor_nan = Some(p),
            Fault::SensorDropout { p } => self.sensor_dropout = Some(p),
            Fault::SensorStuck { at_s } => self.sensor_stuck = Some(at_s),
            Fault::Noise { std } => self.noise = Some(std),
            Fault::Saturate { limit } => self.saturate = Some(limit),
            Fault::BlobBitflip { bit } => self.blob_bitflip = Some(bit),
        }
    }

    /// Whether a fault of `kind` is set.
    pub fn has(&self, kind: FaultKind) -> bool {
        self.faults().iter().any(|f| f.kind() == kind)
    }

    /// The faults, in [`FaultKind::ALL`] order.
    pub fn faults(&self) -> Vec<Fault> {
        let mut v = Vec::new();
        if let Some(p) = self.sensor_nan {
            v.push(Fault::SensorNan { p });
        }
        if let Some(p) = self.sensor_dropout {
            v.push(Fault::SensorDropout { p });
        }
        if let Some(at_s) = self.sensor_stuck {
            v.push(Fault::SensorStuck { at_s });
        }
        if let Some(std) = self.noise {
            v.push(Fault::Noise { std });
        }
        if let Some(limit) = self.saturate {
            v.push(Fault::Saturate { limit });
        }
        if let Some(bit) = self.blob_bitflip {
            v.push(Fault::BlobBitflip { bit });
        }
        v
    }
}

/// How often each injected fault changed something.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FaultCounts {
    /// Ticks with at least one NaN injected.
    pub sensor_nan: u64,
    /// Ticks with a stale reading.
    pub sensor_dropout: u64,
    /// Ticks with a frozen reading.
    pub sensor_stuck: u64,
    /// Ticks with noise added.
    pub noise: u64,
    /// Ticks where the actuator limit clipped the command.
    pub saturate: u64,
}

impl FaultCounts {
    /// `(kind name, count)` in report order (without `blob-bitflip`, which never flies).
    pub fn by_kind(&self) -> [(&'static str, u64); 5] {
        [
            (FaultKind::SensorNan.name(), self.sensor_nan),
            (FaultKind::SensorDropout.name(), self.sensor_dropout),
            (FaultKind::SensorStuck.name(), self.sensor_stuck),
            (FaultKind::Noise.name(), self.noise),
            (FaultKind::Saturate.name(), self.saturate),
        ]
    }
}

/// Flips bit `bit` of `bytes` (byte `bit / 8`, bit `bit % 8`, LSB first).
///
/// # Errors
/// The bit lies past the end of the bytes.
pub fn flip_bit(bytes: &mut [u8], bit: u64) -> Result<(), String> {
    let byte = usize::try_from(bit / 8).ok();
    match byte.and_then(|b| bytes.get_mut(b)) {
        Some(b) => {
            *b ^= 1 << (bit % 8);
            Ok(())
        }
        None => Err(format!(
            "blob-bitflip={bit}: the blob has only {} bits (0..{})",
            bytes.len() as u64 * 8,
            bytes.len() as u64 * 8
        )),
    }
}

/// The sensor path of one robot: turns the true observation into the reading
/// the controller gets.
#[derive(Clone, Debug)]
pub struct SensorPath<const S: usize> {
    prev: Option<[f32; S]>,
    frozen: Option<[f32; S]>,
}

impl<const S: usize> Default for SensorPath<S> {
    fn default() -> Self {
        Self {
            prev: None,
            frozen: None,
        }
    }
}

impl<const S: usize> SensorPath<S> {
    /// Episode start: no previous reading, nothing frozen.
    pub fn start_episode(&mut self) {
        self.prev = None;
        self.frozen = None;
    }

    /// The reading at time `t_s` (s since episode start) of the true observation `truth`.
    pub fn read(
        &mut self,
        faults: &FaultSet,
        truth: &[f32; S],
        t_s: f64,
        rng: &mut DefaultRng,
        counts: &mut FaultCounts,
    ) -> [f32; S] {
        let mut r = *truth;
        if let Some(at) = faults.sensor_stuck {
            // A small tolerance: tick times are sums of 1/60 s.
            if t_s + 1e-9 >= at {
                r = *self.frozen.get_or_insert(r);
                counts.sensor_stuck += 1;
            }
        }
        if let Some(p) = faults.sensor_dropout {
            if unit(rng) < p {
                if let Some(prev) = self.prev {
                    r = prev;
                    counts.sensor_dropout += 1;
                }
            }
        }
        if let Some(std) = faults.noise {
            if std > 0.0 {
                for v in &mut r {
                    *v += std * normal(rng);
                }
                counts.noise += 1;
            }
        }
        if let Some(p) = faults.sensor_nan {
            let mut any = false;
            for v in &mut r {
                if unit(rng) < p {
                    *v = f32::NAN;
                    any = true;
                }
            }
            counts.sensor_nan += u64::from(any);
        }
        self.prev = Some(r);
        r
    }
}

/// The actuator path: applies `saturate` to a command.
pub fn actuate<const A: usize>(
    faults: &FaultSet,
    command: &[f32; A],
    counts: &mut FaultCounts,
) -> [f32; A] {
    match faults.saturate {
        Some(limit) => {
            let out = command.map(|v| v.clamp(-limit, limit));
            if out != *command {
                counts.saturate += 1;
            }
            out
        }
        None => *command,
    }
}

/// `x` as the shortest text that parses back to it, in exponent form where
/// the plain one would run to dozens of digits (1e300, 1e-30).
fn short<T>(x: T) -> String
where
    T: Copy + Into<f64> + std::fmt::Display + std::fmt::LowerExp,
{
    let v: f64 = x.into();
    if v != 0.0 && !(1e-4..1e7).contains(&v.abs()) {
        format!("{x:e}")
    } else {
        x.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_every_form() {
        assert_eq!(
            Fault::parse("sensor-nan").unwrap(),
            Fault::SensorNan { p: DEFAULT_NAN_P }
        );
        assert_eq!(
            Fault::parse("sensor-nan@0.5").unwrap(),
            Fault::SensorNan { p: 0.5 }
        );
        assert_eq!(
            Fault::parse("sensor-dropout").unwrap(),
            Fault::SensorDropout {
                p: DEFAULT_DROPOUT_P
            }
        );
        assert_eq!(
            Fault::parse("sensor-stuck@2.5").unwrap(),
            Fault::SensorStuck { at_s: 2.5 }
        );
        assert_eq!(
            Fault::parse("noise=0.1").unwrap(),
            Fault::Noise { std: 0.1 }
        );
        assert_eq!(
            Fault::parse("saturate=0.3").unwrap(),
            Fault::Saturate { limit: 0.3 }
        );
        assert_eq!(
            Fault::parse("blob-bitflip=12345").unwrap(),
            Fault::BlobBitflip { bit: 12345 }
        );
        for f in FaultSet::parse(&[
            "sensor-nan@0.25",
            "sensor-dropout@0.5",
            "sensor-stuck@1",
            "noise=0.5",
            "saturate=0.5",
            "blob-bitflip=7",
        ])
        .unwrap()
        .faults()
        {
            assert_eq!(Fault::parse(&f.spec()).unwrap(), f);
        }
        // Short where the plain form runs to dozens of digits, and still exact.
        for (given, spec) in [
            ("sensor-stuck@1e300", "sensor-stuck@1e300"),
            ("noise=1e30", "noise=1e30"),
            ("sensor-nan@1e-30", "sensor-nan@1e-30"),
            ("sensor-dropout@0.05", "sensor-dropout@0.05"),
            ("saturate=1234.5", "saturate=1234.5"),
        ] {
            let f = Fault::parse(given).unwrap();
            assert_eq!(f.spec(), spec);
            assert_eq!(Fault::parse(&f.spec()).unwrap(), f);
        }
    }

    #[test]
    fn parse_refuses_bad_specs() {
        for bad in [
            "",
            "sensor",
            "sensor-nan@",
            "sensor-nan@2",
            "sensor-nan@-0.1",
            "sensor-nan@nan",
            "sensor-nan=0.1",
            "sensor-stuck",
            "sensor-stuck@-1",
            "sensor-stuck@inf",
            "noise",
            "noise=",
            "noise=-1",
            "noise=NaN",
            "noise@0.1",
            "saturate=0",
            "saturate=abc",
            "blob-bitflip",
            "blob-bitflip=-3",
            "blob-bitflip=1.5",
        ] {
            let e = Fault::parse(bad).expect_err(bad);
            assert!(!e.is_empty());
        }
        let e = FaultSet::parse(&["noise=0.1", "noise=0.2"]).unwrap_err();
        assert!(e.contains("twice"), "{e}");
    }

    #[test]
    fn bitflip_bounds() {
        let mut b = [0u8; 2];
        flip_bit(&mut b, 9).unwrap();
        assert_eq!(b, [0, 2]);
        assert!(flip_bit(&mut b, 16).is_err());
        assert!(flip_bit(&mut b, u64::MAX).is_err());
    }

    #[test]
    fn sensor_path() {
        let mut rng = sfcomp_core::rng::seeded(1);
        let mut counts = FaultCounts::default();
        let mut path = SensorPath::<3>::default();
        let stuck = FaultSet {
            sensor_stuck: Some(0.5),
            ..Default::default()
        };
        assert_eq!(
            path.read(&stuck, &[1.0, 2.0, 3.0], 0.0, &mut rng, &mut counts),
            [1.0, 2.0, 3.0]
        );
        assert_eq!(
            path.read(&stuck, &[4.0, 5.0, 6.0], 0.5, &mut rng, &mut counts),
            [4.0, 5.0, 6.0]
        );
        assert_eq!(
            path.read(&stuck, &[7.0, 8.0, 9.0], 0.6, &mut rng, &mut counts),
            [4.0, 5.0, 6.0]
        );
        assert_eq!(counts.sensor_stuck, 2);
        let all_nan = FaultSet {
            sensor_nan: Some(1.0),
            ..Default::default()
        };
        let r = path.read(&all_nan, &[1.0; 3], 0.0, &mut rng, &mut counts);
        assert!(r.iter().all(|v| v.is_nan()));
        assert_eq!(counts.sensor_nan, 1);
        let sat = FaultSet {
            saturate: Some(0.5),
            ..Default::default()
        };
        assert_eq!(actuate(&sat, &[0.9, -0.2], &mut counts), [0.5, -0.2]);
        assert_eq!(actuate(&sat, &[0.1, -0.2], &mut counts), [0.1, -0.2]);
        assert_eq!(counts.saturate, 1);
    }
}
