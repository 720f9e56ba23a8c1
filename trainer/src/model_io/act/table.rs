//! The output of `sfcomp act` as a table for people.

use std::io::{self, Write};

use super::{ActOutput, RowShape};

/// An [`ActOutput`] as a table for people (see [`write_table`]).
pub fn table(out: &ActOutput) -> String {
    let mut s = Vec::new();
    // Writing into a Vec cannot fail, and every piece written is a `str`.
    let _ = write_table(out, &mut s);
    String::from_utf8_lossy(&s).into_owned()
}

/// Writes an [`ActOutput`] as a table for people, a line per row as it goes
/// (an answer of a million rows is not first built as one string).
///
/// # Errors
/// The writer's.
pub fn write_table(out: &ActOutput, s: &mut impl Write) -> io::Result<()> {
    let vec = |v: &[f32]| {
        let parts: Vec<String> = v.iter().map(|x| format!("{x:+.5}")).collect();
        format!("[{}]", parts.join(", "))
    };
    writeln!(
        s,
        "{} model {}/{}, rule {}, {}{}, {}",
        out.kind,
        out.env,
        out.features,
        out.rule,
        out.mode,
        if out.reference_compat {
            ", reference-compatible"
        } else {
            ""
        },
        if out.sequence {
            "rows are consecutive steps of one robot"
        } else {
            "each row a fresh robot"
        }
    )?;
    if out.networks != sfcomp_core::arch::Arch::REFERENCE {
        writeln!(s, "networks: {} (not the reference's)", out.networks)?;
    }
    let extra = match out.rule {
        "sfgpi" => "candidate  max q",
        "dacgpi" => "heads      max kappa",
        "msf" | "sfcpi" => "composed std",
        "dac" => "composed std           max kappa",
        _ => "q",
    };
    writeln!(s, "{:>4}  {:<28}  {extra}", "row", "action")?;
    let max = |m: &[f32]| m.iter().fold(f32::NEG_INFINITY, |acc, x| acc.max(*x));
    for (i, a) in out.actions.iter().enumerate() {
        use std::fmt::Write as _;
        let mut line = format!("{i:>4}  {:<28}", vec(a));
        let q = out
            .q
            .as_ref()
            .and_then(|q| q.row(i).map(|v| (q.shape(), v)));
        let kappa = out.kappa.as_ref().and_then(|k| k.row(i)).map(max);
        let chosen = out.chosen.as_ref().and_then(|c| c.row(i));
        let std = out.composed_std.as_ref().and_then(|c| c.row(i));
        match out.rule {
            "sfgpi" => {
                if let (Some(c), Some((_, q))) = (chosen, q) {
                    let _ = write!(line, "  {:<9}  {:+.5}", c[0], max(q));
                }
            }
            "dacgpi" => {
                if let (Some(c), Some(k)) = (chosen, kappa) {
                    let _ = write!(line, "  {:<9}  {k:+.5}", format!("{c:?}"));
                }
            }
            "msf" | "sfcpi" | "dac" => {
                if let Some(sd) = std {
                    let _ = write!(line, "  {:<21}", vec(sd));
                }
                if let Some(k) = kappa {
                    let _ = write!(line, "  {k:+.5}");
                }
            }
            _ => {
                if let Some((RowShape::Scalar, [v])) = q {
                    let _ = write!(line, "  {v:+.5}");
                }
            }
        }
        writeln!(s, "{}", line.trim_end())?;
    }
    // The diagnostics this rule gives (the JSON fields that are present).
    let given: Vec<&str> = [
        ("q", out.q.is_some()),
        ("impact", out.impact.is_some()),
        ("advantage", out.advantage.is_some()),
        ("kappa", out.kappa.is_some()),
        ("gating", out.gating.is_some()),
        ("composed_std", out.composed_std.is_some()),
        ("chosen", out.chosen.is_some()),
    ]
    .into_iter()
    .filter_map(|(name, present)| present.then_some(name))
    .collect();
    if out.kind == "composition" && !given.is_empty() {
        writeln!(s, "(all diagnostics: {}: --json)", given.join(", "))?;
    }
    Ok(())
}
