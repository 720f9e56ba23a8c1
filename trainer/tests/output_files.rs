//! The files `sfcomp export` and `sfcomp import-torch` write with `-o`: a
//! device node, FIFO or symlink stays what it is (written through, or its
//! target replaced); a failed write leaves neither a half-written file nor a
//! temporary beside it, keeps the file that was there, and names the output
//! the user gave; a directory is refused before anything is written; and no
//! command writes over a file it reads (an input, or a file of the run folder
//! `export --run` reads).

use std::ffi::OsStr;
use std::os::unix::fs::FileTypeExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod support;
use support::{sfcomp, text, Scratch};

fn golden_blob() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../firmware-sim/assets/pm2d_regular.sfc")
}

fn golden_weights() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/data/golden/pm2d_regular/weights.safetensors")
}

/// `sfcomp export --blob <golden> --format <format> ... -o <out>`: no run needed.
fn export_args(format: &str, out: &Path) -> Vec<std::ffi::OsString> {
    let mut a: Vec<std::ffi::OsString> = ["export", "--blob"].map(Into::into).into();
    a.push(golden_blob().into());
    for s in [
        "--format",
        format,
        "--board",
        "netduinoplus2",
        "--generation",
        "1",
        "-o",
    ] {
        a.push(s.into());
    }
    a.push(out.into());
    a
}

fn import_args(weights: &Path, out: &Path) -> Vec<std::ffi::OsString> {
    let mut a: Vec<std::ffi::OsString> = ["import-torch", "--weights"].map(Into::into).into();
    a.push(weights.into());
    for s in ["--env", "pointmass2d", "--features", "regular", "-o"] {
        a.push(s.into());
    }
    a.push(out.into());
    a
}

/// The command's stderr, after checking it exited with `code` and said `error: `.
#[track_caller]
fn fails_with(o: &Output, code: i32) -> String {
    let err = text(&o.stderr);
    assert_eq!(o.status.code(), Some(code), "stderr: {err}");
    assert!(
        err.starts_with("error: ") && !err.contains("panicked"),
        "{err}"
    );
    err
}

/// The names in `dir`, sorted.
fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// A character device like `/dev/<what>`, made in `dir` (never the real one);
/// `None` where mknod is not permitted (not root, or a container without the
/// capability), and the caller skips, saying so.
fn char_device(dir: &Path, name: &str, major_minor: &str) -> Option<PathBuf> {
    let p = dir.join(name);
    let (major, minor) = major_minor.split_once(':').unwrap();
    let ok = Command::new("mknod")
        .args(["-m", "666"])
        .arg(&p)
        .args(["c", major, minor])
        .status()
        .is_ok_and(|s| s.success());
    // A folder on a `nodev` mount takes the node but refuses to open it.
    let opens = ok && std::fs::OpenOptions::new().write(true).open(&p).is_ok();
    if !opens {
        let _ = std::fs::remove_file(&p);
    }
    opens.then_some(p)
}

fn is_char_device(p: &Path) -> bool {
    std::fs::symlink_metadata(p).is_ok_and(|m| m.file_type().is_char_device())
}

#[test]
fn device_nodes_are_written_through_and_never_replaced() {
    let dir = Scratch::new("out-devices");
    std::fs::create_dir_all(&dir).unwrap();
    let (Some(full), Some(null)) = (
        char_device(&dir, "full", "1:7"),
        char_device(&dir, "null", "1:3"),
    ) else {
        eprintln!("SKIPPED device_nodes_are_written_through_and_never_replaced: mknod is not permitted here");
        return;
    };
    // A plain blob (sfc) comes from a run; it goes through the same write.
    for format in ["bin", "ihex"] {
        let args = export_args(format, &full);
        // /dev/full takes no byte: the write error is the command's (exit 1).
        let err = fails_with(&sfcomp(&args), 1);
        assert!(err.contains("No space left on device"), "{err}");
        assert!(err.contains(&*full.to_string_lossy()), "{err}");
        assert!(is_char_device(&full), "{format}: the node was replaced");
        let o = sfcomp(&export_args(format, &null));
        assert!(o.status.success(), "{}", text(&o.stderr));
        assert!(is_char_device(&null), "{format}: the node was replaced");
    }
    let err = fails_with(&sfcomp(&import_args(&golden_weights(), &full)), 1);
    assert!(err.contains("No space left on device"), "{err}");
    assert!(is_char_device(&full));
    assert_eq!(names(&dir), ["full", "null"], "nothing beside the nodes");
}

#[test]
fn a_fifo_is_written_through() {
    let dir = Scratch::new("out-fifo");
    std::fs::create_dir_all(&dir).unwrap();
    let fifo = dir.join("pipe");
    assert!(Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    let (tx, rx) = std::sync::mpsc::channel();
    let reader = fifo.clone();
    // Detached: were the FIFO replaced, this open would wait for ever, and
    // the test fails on the timeout below instead.
    std::thread::spawn(move || {
        let _ = tx.send(std::fs::read(&reader).map(|b| b.len()));
    });
    let o = sfcomp(&export_args("bin", &fifo));
    assert!(o.status.success(), "{}", text(&o.stderr));
    assert!(
        std::fs::symlink_metadata(&fifo)
            .unwrap()
            .file_type()
            .is_fifo(),
        "the FIFO was replaced"
    );
    let got = rx
        .recv_timeout(std::time::Duration::from_secs(30))
        .expect("the reader got the image")
        .unwrap();
    let blob = std::fs::metadata(golden_blob()).unwrap().len() as usize;
    assert_eq!(got, 64 + blob, "slot header + blob");
    assert_eq!(names(&dir), ["pipe"]);
}

/// stdout is an output too: with its reader gone (`sfcomp ... | head -1`) or
/// onto a full device, a command says so and exits 1 instead of panicking.
#[test]
fn a_stdout_that_cannot_be_written_is_an_error_not_a_panic() {
    // A pipe whose read end is closed before the command starts.
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let o = Command::new(env!("CARGO_BIN_EXE_sfcomp"))
        .args(["train", "--help-config"])
        .stdout(writer)
        .output()
        .unwrap();
    let err = fails_with(&o, 1);
    assert!(
        err.contains("cannot write to stdout") && err.contains("Broken pipe"),
        "{err}"
    );
    // /dev/full: the export itself is written, its report line cannot be.
    let dir = Scratch::new("stdout-full");
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("slot.bin");
    let o = Command::new(env!("CARGO_BIN_EXE_sfcomp"))
        .args(export_args("bin", &out))
        .stdout(std::fs::File::create("/dev/full").unwrap())
        .output()
        .unwrap();
    let err = fails_with(&o, 1);
    assert!(err.contains("cannot write to stdout"), "{err}");
    assert!(out.is_file());
}

#[test]
fn a_symlink_output_replaces_its_target_and_stays_a_link() {
    let dir = Scratch::new("out-symlink");
    let sub = dir.join("sub");
    std::fs::create_dir_all(&sub).unwrap();
    let target = sub.join("target.bin");
    std::fs::write(&target, b"old").unwrap();
    // Relative to the link's folder, not to the working directory.
    let link = dir.join("link.bin");
    std::os::unix::fs::symlink("sub/target.bin", &link).unwrap();
    // A dangling link: its target is the file to create.
    let dangling = dir.join("dangling.bin");
    std::os::unix::fs::symlink("sub/new.bin", &dangling).unwrap();
    let link_of_link = dir.join("link2.bin");
    std::os::unix::fs::symlink("link.bin", &link_of_link).unwrap();
    for out in [&link, &dangling, &link_of_link] {
        let o = sfcomp(&export_args("bin", out));
        assert!(o.status.success(), "{}", text(&o.stderr));
        assert!(std::fs::symlink_metadata(out)
            .unwrap()
            .file_type()
            .is_symlink());
    }
    let image = std::fs::read(&target).unwrap();
    assert_eq!(&image[64..], std::fs::read(golden_blob()).unwrap());
    assert_eq!(std::fs::read(sub.join("new.bin")).unwrap(), image);
    assert_eq!(names(&sub), ["new.bin", "target.bin"], "no temporary left");
    assert_eq!(
        names(&dir),
        ["dangling.bin", "link.bin", "link2.bin", "sub"]
    );
}

/// A file replaced keeps its permissions: a private (0600) output stays
/// private, an executable one executable. (A file the process may not write
/// is refused; as root every file is writable, so that is not tested here.)
#[test]
fn a_replaced_output_keeps_its_permissions() {
    use std::os::unix::fs::PermissionsExt;
    let dir = Scratch::new("out-mode");
    let sub = dir.join("sub");
    std::fs::create_dir_all(&sub).unwrap();
    for mode in [0o600, 0o755] {
        let out = sub.join(format!("m{mode:o}.bin"));
        std::fs::write(&out, b"old").unwrap();
        std::fs::set_permissions(&out, std::fs::Permissions::from_mode(mode)).unwrap();
        let o = sfcomp(&export_args("bin", &out));
        assert!(o.status.success(), "{}", text(&o.stderr));
        let m = std::fs::metadata(&out).unwrap();
        assert_eq!(m.permissions().mode() & 0o777, mode);
        assert_ne!(std::fs::read(&out).unwrap(), b"old");
    }
}

/// Runs `sfcomp <args>` with writes beyond `kib` KiB failing with EFBIG
/// (RLIMIT_FSIZE, with SIGXFSZ ignored so that the write reports it): a
/// full disk that needs neither root nor a mount.
fn with_file_size_limit(kib: u32, args: &[std::ffi::OsString]) -> Output {
    Command::new("sh")
        .arg("-c")
        .arg(format!(
            "trap '' XFSZ; ulimit -f {}; exec \"$0\" \"$@\"",
            kib * 2
        ))
        .arg(env!("CARGO_BIN_EXE_sfcomp"))
        .args(args)
        .output()
        .expect("run sh")
}

#[test]
fn a_failed_write_leaves_no_part_and_keeps_the_old_file() {
    let dir = Scratch::new("out-efbig");
    std::fs::create_dir_all(&dir).unwrap();
    let old = b"the file that was there\n";
    for (name, args) in [
        ("g.sfc", import_args(&golden_weights(), &dir.join("g.sfc"))),
        ("x.bin", export_args("bin", &dir.join("x.bin"))),
        ("x.hex", export_args("ihex", &dir.join("x.hex"))),
        ("keep", import_args(&golden_weights(), &dir.join("keep"))),
    ] {
        let out = dir.join(name);
        std::fs::write(&out, old).unwrap();
        let err = fails_with(&with_file_size_limit(50, &args), 1);
        assert!(err.contains("File too large"), "{name}: {err}");
        // The file the user named, not the temporary; and no "checkpoint".
        assert!(
            err.contains(&format!("{}:", out.display())),
            "{name}: {err}"
        );
        assert!(
            !err.contains(".tmp") && !err.contains("checkpoint"),
            "{err}"
        );
        assert_eq!(std::fs::read(&out).unwrap(), old, "{name} was changed");
        assert_eq!(names(&dir), [name], "{name}: a temporary was left");
        std::fs::remove_file(&out).unwrap();
    }
    // Nothing there before: nothing there after.
    let err = fails_with(
        &with_file_size_limit(50, &import_args(&golden_weights(), &dir.join("n.sfc"))),
        1,
    );
    assert!(err.contains("File too large"), "{err}");
    assert!(names(&dir).is_empty(), "{:?}", names(&dir));
    // Nor the folders it had to create for it.
    let nested = dir.join("new").join("deeper").join("n.sfc");
    for args in [
        import_args(&golden_weights(), &nested),
        export_args("bin", &nested),
    ] {
        let err = fails_with(&with_file_size_limit(50, &args), 1);
        assert!(err.contains("File too large"), "{err}");
        assert!(names(&dir).is_empty(), "{:?}", names(&dir));
    }
}

#[test]
fn a_directory_as_output_is_refused_before_anything_is_written() {
    let dir = Scratch::new("out-dir");
    let adir = dir.join("adir");
    std::fs::create_dir_all(&adir).unwrap();
    let slash = |p: &Path| {
        let mut s = p.as_os_str().to_os_string();
        s.push("/");
        PathBuf::from(s)
    };
    for out in [adir.clone(), slash(&adir), slash(&dir.join("newdir"))] {
        for args in [
            export_args("bin", &out),
            import_args(&golden_weights(), &out),
        ] {
            let err = fails_with(&sfcomp(&args), 1);
            assert!(err.contains(&*out.to_string_lossy()), "{err}");
            assert!(err.contains("directory"), "{err}");
            assert_eq!(names(&dir), ["adir"], "{}", out.display());
            assert!(names(&adir).is_empty());
        }
    }
}

#[test]
fn import_never_writes_over_its_own_input() {
    let dir = Scratch::new("out-import-input");
    std::fs::create_dir_all(&dir).unwrap();
    let w = dir.join("w.st");
    std::fs::copy(golden_weights(), &w).unwrap();
    let before = std::fs::read(&w).unwrap();
    let hard = dir.join("hard.st");
    std::fs::hard_link(&w, &hard).unwrap();
    let sym = dir.join("sym.st");
    std::os::unix::fs::symlink("w.st", &sym).unwrap();
    let dotted = dir.join(".").join("w.st");
    for out in [&w, &hard, &sym, &dotted] {
        let err = fails_with(&sfcomp(&import_args(&w, out)), 2);
        assert!(
            err.contains(&format!("{} is an input of this command", out.display())),
            "{err}"
        );
        assert!(err.contains(&format!("--weights {}", w.display())), "{err}");
        assert_eq!(std::fs::read(&w).unwrap(), before);
    }
    // The per-network flags are inputs as much.
    let torch =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/golden/pm2d_regular/torch");
    let policy = dir.join("policy");
    std::fs::copy(torch.join("policy"), &policy).unwrap();
    let (sf1, sf2) = (torch.join("sf1"), torch.join("sf2"));
    let args: Vec<&OsStr> = vec![
        "import-torch".as_ref(),
        "--policy".as_ref(),
        policy.as_os_str(),
        "--sf1".as_ref(),
        sf1.as_os_str(),
        "--sf2".as_ref(),
        sf2.as_os_str(),
        "--env".as_ref(),
        "pointmass2d".as_ref(),
        "--features".as_ref(),
        "regular".as_ref(),
        "-o".as_ref(),
        policy.as_os_str(),
    ];
    let err = fails_with(&sfcomp(&args), 2);
    assert!(err.contains("(it reads --policy "), "{err}");
    assert_eq!(
        std::fs::read(&policy).unwrap(),
        std::fs::read(torch.join("policy")).unwrap()
    );
}

#[test]
fn export_never_writes_over_a_file_of_the_run_it_reads() {
    let dir = Scratch::new("out-export-run");
    let run = dir.join("run1");
    let o = sfcomp(&[
        OsStr::new("train"),
        "--preset".as_ref(),
        "tiny".as_ref(),
        "--set".as_ref(),
        "episodes=1".as_ref(),
        "--out".as_ref(),
        run.as_os_str(),
        "--progress".as_ref(),
        "quiet".as_ref(),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    std::fs::write(run.join("notes.txt"), b"mine\n").unwrap();
    let manifest = run.join("checkpoint/manifest.json");
    let mut files: Vec<PathBuf> = [
        "config.toml",
        "metrics.jsonl",
        "model.sfc",
        "best.sfc",
        "notes.txt",
    ]
    .iter()
    .map(|n| run.join(n))
    .collect();
    files.push(manifest.clone());
    // Not there yet, but the checkpoint's folder: the next save would meet it.
    files.push(run.join("checkpoint/mine.sfc"));
    let contents = |fs: &[PathBuf]| -> Vec<Option<Vec<u8>>> {
        fs.iter().map(|f| std::fs::read(f).ok()).collect()
    };
    let before = contents(&files);
    for out in &files {
        for best in [false, true] {
            let mut args: Vec<&OsStr> = vec!["export".as_ref(), "--run".as_ref(), run.as_os_str()];
            if best {
                args.push("--best".as_ref());
            }
            args.extend(["-o".as_ref(), out.as_os_str()]);
            let err = fails_with(&sfcomp(&args), 2);
            assert!(
                err.contains(&format!(
                    "{} is an input of this command (it reads the run's",
                    out.display()
                )),
                "{err}"
            );
        }
    }
    assert_eq!(contents(&files), before, "a file of the run changed");
    // A new file in the run folder is no input: written.
    let fresh = run.join("export.sfc");
    let o = sfcomp(&[
        OsStr::new("export"),
        "--run".as_ref(),
        run.as_os_str(),
        "-o".as_ref(),
        fresh.as_os_str(),
    ]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    let blob = std::fs::read(&fresh).unwrap();
    assert_eq!(
        blob.len(),
        std::fs::read(run.join("model.sfc")).unwrap().len()
    );
}

#[test]
fn the_temporary_is_always_a_new_file() {
    let dir = Scratch::new("out-temp-name");
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("x.sfc");
    // What a fixed temporary name (`x.sfc.tmp`) would have written over: a
    // file of the user's, and a symlink planted at that name.
    let mine = dir.join("x.sfc.tmp");
    std::fs::write(&mine, b"mine").unwrap();
    let victim = dir.join("victim.txt");
    std::fs::write(&victim, b"untouched").unwrap();
    let planted = dir.join("y.sfc.tmp");
    std::os::unix::fs::symlink(&victim, &planted).unwrap();
    for o in [&out, &dir.join("y.sfc")] {
        let r = sfcomp(&import_args(&golden_weights(), o));
        assert!(r.status.success(), "{}", text(&r.stderr));
        let r = sfcomp(&export_args("bin", o));
        assert!(r.status.success(), "{}", text(&r.stderr));
    }
    assert_eq!(std::fs::read(&mine).unwrap(), b"mine");
    assert_eq!(std::fs::read(&victim).unwrap(), b"untouched");
    assert!(std::fs::symlink_metadata(&planted)
        .unwrap()
        .file_type()
        .is_symlink());
    // An input named like the temporary of the output.
    let input = dir.join("in.sfc.tmp");
    std::fs::copy(golden_blob(), &input).unwrap();
    let mut a: Vec<std::ffi::OsString> = ["export", "--blob"].map(Into::into).into();
    a.push(input.clone().into());
    a.extend(
        [
            "--format",
            "bin",
            "--board",
            "netduinoplus2",
            "--generation",
            "1",
            "-o",
        ]
        .map(Into::into),
    );
    a.push(dir.join("in.sfc").into());
    let r = sfcomp(&a);
    assert!(r.status.success(), "{}", text(&r.stderr));
    assert_eq!(
        std::fs::read(&input).unwrap(),
        std::fs::read(golden_blob()).unwrap()
    );
    assert_eq!(
        names(&dir),
        [
            "in.sfc",
            "in.sfc.tmp",
            "victim.txt",
            "x.sfc",
            "x.sfc.tmp",
            "y.sfc",
            "y.sfc.tmp"
        ],
        "no temporary left"
    );
}

/// `-o -` is standard output, as for most Unix tools: the same bytes as a
/// file would get, the "wrote" line on stderr, no file named `-`; a binary
/// output onto a terminal is refused instead of filling the screen.
#[test]
fn a_dash_output_is_standard_output_and_no_binary_goes_to_a_terminal() {
    let dir = Scratch::new("dash-output");
    std::fs::create_dir_all(&dir).unwrap();
    let run_in_dir = |args: &[std::ffi::OsString]| {
        Command::new(env!("CARGO_BIN_EXE_sfcomp"))
            .args(args)
            .current_dir(&dir)
            .output()
            .unwrap()
    };
    let weights = golden_weights();
    let cases = [
        ("bin", export_args("bin", Path::new("-"))),
        ("ihex", export_args("ihex", Path::new("-"))),
        ("import", import_args(&weights, Path::new("-"))),
    ];
    for (what, args) in &cases {
        let o = run_in_dir(args);
        assert!(o.status.success(), "{what}: {}", text(&o.stderr));
        let file = dir.join(format!("{what}.out"));
        let to_file: Vec<std::ffi::OsString> = match *what {
            "import" => import_args(&weights, &file),
            f => export_args(f, &file),
        };
        assert!(run_in_dir(&to_file).status.success());
        assert_eq!(o.stdout, std::fs::read(&file).unwrap(), "{what}");
        assert!(text(&o.stderr).contains("wrote standard output"), "{what}");
        assert!(!dir.join("-").exists(), "{what} wrote a file named -");
        // Onto a file opened for appending (`>> log`): after what was there,
        // which a replacement by rename would lose.
        let log = dir.join("log");
        std::fs::write(&log, b"before\n").unwrap();
        let appending = std::fs::OpenOptions::new().append(true).open(&log).unwrap();
        let o = Command::new(env!("CARGO_BIN_EXE_sfcomp"))
            .args(args)
            .current_dir(&dir)
            .stdout(appending)
            .output()
            .unwrap();
        assert!(o.status.success(), "{what}: {}", text(&o.stderr));
        let mut want = b"before\n".to_vec();
        want.extend(std::fs::read(&file).unwrap());
        assert_eq!(std::fs::read(&log).unwrap(), want, "{what}");
        std::fs::remove_file(&log).unwrap();
        std::fs::remove_file(&file).unwrap();
    }
    // On a terminal (script(1) runs the command on a pseudo-terminal): the
    // binary outputs are refused with exit 2, Intel HEX (text) is written.
    for (what, args) in &cases {
        let line: Vec<String> = std::iter::once(env!("CARGO_BIN_EXE_sfcomp").to_string())
            .chain(args.iter().map(|a| a.to_string_lossy().into_owned()))
            .collect();
        let o = Command::new("script")
            .args(["-qec", &line.join(" "), "/dev/null"])
            .current_dir(&dir)
            .output()
            .expect("script(1), from util-linux");
        let shown = text(&o.stdout);
        if *what == "ihex" {
            assert_eq!(o.status.code(), Some(0), "{shown}");
            assert!(shown.starts_with(':'), "{shown}");
        } else {
            assert_eq!(o.status.code(), Some(2), "{what}: {shown}");
            assert!(
                shown.contains("standard output is a terminal") && shown.contains("-o FILE"),
                "{what}: {shown}"
            );
        }
        assert!(!dir.join("-").exists());
    }
}
