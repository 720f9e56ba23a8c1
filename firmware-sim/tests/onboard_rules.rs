//! The on-board module's rule (see its docs): `core` and `sfcomp-core` only, no
//! heap, no unsafe, no panicking shortcuts. The `#![no_std]` build
//! (`cargo build -p sfcomp-firmware-sim --no-default-features --lib`) proves
//! the std part; this scan also catches what a no_std build would let through
//! (`alloc`, panicking helpers) and keeps the rule written down.

const SOURCE: &str = include_str!("../src/onboard.rs");
/// The firmware's choice of the model from its flash slots: on-board too.
const SLOTS: &str = include_str!("../src/slots.rs");

/// The code of the modules with `//` comments removed (doc comments included).
fn code() -> String {
    [SOURCE, SLOTS]
        .concat()
        .lines()
        .map(|l| match l.find("//") {
            Some(i) => &l[..i],
            None => l,
        })
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn onboard_uses_only_core_and_sfcomp_core() {
    let code = code();
    for banned in [
        "std::",
        "alloc::",
        "extern crate",
        "Vec<",
        "vec!",
        "String",
        "Box<",
        "Rc<",
        "Arc<",
        "format!",
        "print!",
        "println!",
        "eprintln!",
        "dbg!",
        "HashMap",
        "BTreeMap",
        "Instant",
        "unsafe ",
        "unsafe{",
        ".unwrap()",
        ".expect(",
        "panic!",
        "unreachable!",
        "todo!",
        "unimplemented!",
    ] {
        assert!(
            !code.contains(banned),
            "src/onboard.rs or src/slots.rs uses `{banned}`: the on-board modules are core + sfcomp-core only"
        );
    }
    for line in code
        .lines()
        .map(str::trim)
        .filter(|l| l.starts_with("use "))
    {
        assert!(
            line.starts_with("use core::") || line.starts_with("use sfcomp_core::"),
            "src/onboard.rs or src/slots.rs imports outside core/sfcomp-core: {line}"
        );
    }
}

#[test]
fn onboard_states_its_rule_and_forbids_unsafe() {
    assert!(SOURCE.contains("#![forbid(unsafe_code)]"));
    assert!(SOURCE.contains("Rule of this module: `core` and `sfcomp-core` only."));
}
