//! Writes the blob of a golden weight set: `cargo run -p sfcomp-tests --bin golden_blob -- pm2d_regular out.sfc`.
//! A binary, not an example: examples get the package's dev-dependencies (the
//! trainer and the firmware simulator), which this needs none of.
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let (Some(set), Some(out)) = (args.get(1), args.get(2)) else {
        eprintln!("usage: golden_blob <pm2d_regular|ptr2d_regular|pm2d_simple> <out.sfc>");
        std::process::exit(2);
    };
    if !sfcomp_tests::GOLDEN_SETS.contains(&set.as_str()) {
        eprintln!(
            "unknown golden set `{set}` (expected one of {:?})",
            sfcomp_tests::GOLDEN_SETS
        );
        std::process::exit(2);
    }
    let g = sfcomp_tests::load_golden(set);
    if let Err(e) = std::fs::write(out, &g.blob) {
        eprintln!("cannot write {out}: {e}");
        std::process::exit(1);
    }
    println!("{out}: {} bytes", g.blob.len());
}
