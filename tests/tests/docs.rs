//! The user documents (`README.md`, `docs/**/*.md`, `tests/data/golden/README.md`)
//! checked against the repository:
//!
//! - every relative link resolves, and every repository path they name
//!   (`core/...`, `trainer/...`, `docs/...`, ...) and every file name in
//!   inline code exists (or is one of the names sfcomp writes, listed below);
//! - they speak of the software, not of how it was developed: no issues,
//!   sessions or project lead;
//! - every command line of the README's runnable blocks (fenced with the info
//!   string `sh runnable`) runs as printed, in a scratch folder that mirrors the
//!   repository, with `sfcomp` and `sfcomp-firmware-sim` on `PATH`.
//!
//! The binaries are taken from `$SFCOMP_BIN_DIR` if set, else from this test's
//! own profile folder (`cargo test --workspace` and the README's set-up,
//! `./scripts/quickstart.sh`, build them there), else from `target/release`
//! (`cargo build --release -p sfcomp-trainer -p sfcomp-firmware-sim`).

use std::collections::BTreeSet;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

use sfcomp_tests::bin_dir;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

/// Folders that are build or run outputs, never part of the repository.
const SKIP_DIRS: [&str; 5] = ["target", ".git", "runs", "results", "node_modules"];

fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(entries) = fs::read_dir(dir) else {
        return;
    };
    let mut entries: Vec<_> = entries.filter_map(Result::ok).map(|e| e.path()).collect();
    entries.sort();
    for p in entries {
        let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if p.is_dir() {
            if !SKIP_DIRS.contains(&name) {
                walk(&p, out);
            }
        } else {
            out.push(p);
        }
    }
}

/// The user documents, relative to the root.
fn user_docs() -> Vec<PathBuf> {
    let root = root();
    let mut files = Vec::new();
    walk(&root.join("docs"), &mut files);
    let mut docs: Vec<PathBuf> = files
        .into_iter()
        .filter(|p| p.extension().is_some_and(|e| e == "md"))
        .filter_map(|p| p.strip_prefix(&root).ok().map(Path::to_path_buf))
        .collect();
    docs.insert(0, PathBuf::from("README.md"));
    docs.push(PathBuf::from("tests/data/golden/README.md"));
    docs
}

fn read(rel: &Path) -> String {
    fs::read_to_string(root().join(rel)).unwrap_or_else(|e| panic!("{}: {e}", rel.display()))
}

/// Every file's name anywhere in the repository (outputs excluded).
fn repo_basenames() -> BTreeSet<String> {
    let mut files = Vec::new();
    walk(&root(), &mut files);
    files
        .iter()
        .filter_map(|p| p.file_name()?.to_str().map(str::to_owned))
        .collect()
}

/// Names of files that sfcomp writes (run folders, experiments, reports) or
/// that a user supplies; the documents describe them, the repository does not
/// hold them.
const WRITTEN_NAMES: &[&str] = &[
    // run folder (docs/training.md)
    "config.toml",
    "metrics.jsonl",
    "state.safetensors",
    "buffer.safetensors",
    "best.sfc",
    "model.sfc",
    "manifest.json",
    ".sfcomp.lock",
    // experiments (docs/results.md)
    "curves.csv",
    "final.csv",
    "experiment.json",
    "primitives-pointmass2d.csv",
    "primitives-pointer2d.csv",
    "kappa.csv",
    // tuning (docs/tuning.md)
    "trials.csv",
    "best.json",
    "best.toml",
    "history.png",
    "importances.png",
    "tune.json",
    "study.db",
    "submit.sh",
    // the reference's saved networks and user files in examples
    "policy.safetensors",
    "weights.safetensors",
    "trace.csv",
    "in.json",
    "steps.json",
    "pm2d.sfc",
    "sac.sfc",
    "nostd.sfc",
    "report.json",
    // files of the reference implementation, named where docs/import-act.md explains it
    "sac.py",
];

const NAME_EXTS: &[&str] = &[
    "rs",
    "md",
    "toml",
    "sh",
    "py",
    "json",
    "jsonl",
    "csv",
    "png",
    "svg",
    "sfc",
    "safetensors",
    "ttf",
    "c",
    "x",
    "lock",
];

/// Top-level entries of the repository: a token starting with one of these
/// names a repository path.
const TOP: &[&str] = &[
    "core/",
    "trainer/",
    "firmware-sim/",
    "tests/",
    "docs/",
    "scripts/",
    ".cargo/",
    ".ci/",
];

fn is_path_char(c: char) -> bool {
    c.is_ascii_alphanumeric() || matches!(c, '_' | '.' | '/' | '-' | '+')
}

/// Markdown link targets `](target)` with their line numbers.
fn link_targets(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        // Links are not looked for inside code spans (`x[i](j)` is code).
        let prose: String = line.split('`').step_by(2).collect::<Vec<_>>().join(" ");
        let mut rest = prose.as_str();
        while let Some(i) = rest.find("](") {
            rest = &rest[i + 2..];
            let end = rest.find(')').unwrap_or(rest.len());
            let target = rest[..end].trim();
            let target = target.split_whitespace().next().unwrap_or("");
            let target = target.trim_start_matches('<').trim_end_matches('>');
            out.push((n + 1, target.to_owned()));
            rest = &rest[end..];
        }
    }
    out
}

/// Repository paths named anywhere in the text (prose, code spans, code blocks).
fn repo_paths(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let chars: Vec<(usize, char)> = line.char_indices().collect();
        for (k, &(i, _)) in chars.iter().enumerate() {
            // A path starts the token: not "x/core/", "firmware-sim/tests/"; "./core/" is fine.
            let before_ok = k == 0 || {
                let p = chars[k - 1].1;
                !(p.is_ascii_alphanumeric() || matches!(p, '_' | '-' | '/' | '+'))
            };
            if !before_ok {
                continue;
            }
            let tail = &line[i..];
            if !TOP.iter().any(|t| tail.starts_with(t)) {
                continue;
            }
            let len = tail.find(|c: char| !is_path_char(c)).unwrap_or(tail.len());
            let mut token = &tail[..len];
            let next = tail[len..].chars().next();
            token = token.trim_end_matches(['.', ',', ':', ';']);
            if matches!(next, Some('*' | '<' | '{' | '$' | '[')) {
                // A pattern or placeholder: only its folder must exist.
                token = &token[..token.rfind('/').map_or(0, |j| j + 1)];
            }
            if !token.is_empty() {
                out.push((n + 1, token.to_owned()));
            }
        }
    }
    out
}

/// Inline code spans outside fenced blocks.
fn inline_code(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    let mut fenced = false;
    for (n, line) in text.lines().enumerate() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
            continue;
        }
        if fenced {
            continue;
        }
        let parts: Vec<&str> = line.split('`').collect();
        for (k, part) in parts.iter().enumerate() {
            if k % 2 == 1 && k + 1 < parts.len() {
                out.push((n + 1, (*part).to_owned()));
            }
        }
    }
    out
}

/// A lone file name (`name.ext`, no folder) in a code span.
fn bare_file_name(span: &str) -> Option<&str> {
    let s = span.trim();
    if s.is_empty()
        || s.starts_with('-')
        || s.contains(|c: char| !is_path_char(c))
        || s.contains('/')
    {
        return None;
    }
    let (stem, ext) = s.rsplit_once('.')?;
    (!stem.is_empty() && NAME_EXTS.contains(&ext)).then_some(s)
}

#[test]
fn links_and_file_names_exist() {
    let root = root();
    let names = repo_basenames();
    let mut missing = Vec::new();
    for doc in user_docs() {
        let text = read(&doc);
        let dir = doc.parent().unwrap_or(Path::new(""));
        for (line, target) in link_targets(&text) {
            if target.is_empty()
                || target.starts_with('#')
                || target.contains("://")
                || target.starts_with("mailto:")
            {
                continue;
            }
            let path = target.split('#').next().unwrap_or("");
            if !root.join(dir).join(path).exists() {
                missing.push(format!("{}:{line}: link {target}", doc.display()));
            }
        }
        for (line, path) in repo_paths(&text) {
            if !root.join(&path).exists() {
                missing.push(format!("{}:{line}: path {path}", doc.display()));
            }
        }
        for (n, l) in text.lines().enumerate() {
            // The method's account is docs/method.md; nothing outside the repository is cited.
            for outside in [
                "spec/method.md",
                "spec `method.md`",
                "shared/spec",
                "shared/",
            ] {
                if l.contains(outside) {
                    missing.push(format!(
                        "{}:{}: outside the repository: {outside}",
                        doc.display(),
                        n + 1
                    ));
                }
            }
        }
        for (line, span) in inline_code(&text) {
            if let Some(name) = bare_file_name(&span) {
                if !names.contains(name) && !WRITTEN_NAMES.contains(&name) {
                    missing.push(format!("{}:{line}: file name {name}", doc.display()));
                }
            }
        }
    }
    assert!(
        missing.is_empty(),
        "documents name files that do not exist:\n  {}",
        missing.join("\n  ")
    );
}

/// Words of a text, lower-case, each with the character before it.
fn words(text: &str) -> Vec<(char, String)> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut before = ' ';
    let mut prev = ' ';
    for c in text.chars().chain([' ']) {
        if c.is_alphanumeric() {
            if cur.is_empty() {
                before = prev;
            }
            cur.extend(c.to_lowercase());
        } else if !cur.is_empty() {
            out.push((before, std::mem::take(&mut cur)));
        }
        prev = c;
    }
    out
}

/// Where a document speaks of the development process rather than the
/// software: issues ("the issue", "issue 6"; not "dual-issue", a kind of CPU),
/// sessions (not "training session", a stretch of `sfcomp train` between
/// resumes) and the project lead.
fn process_talk(text: &str) -> Vec<String> {
    let w = words(text);
    let mut hits = Vec::new();
    for (k, (before, word)) in w.iter().enumerate() {
        let prev = k.checked_sub(1).map(|j| w[j].1.as_str()).unwrap_or("");
        let hit = match word.as_str() {
            "issue" | "issues" => *before != '-',
            "session" | "sessions" => prev != "training",
            "lead" => prev == "project" || prev == "the",
            _ => false,
        };
        if hit {
            hits.push(format!("{prev} {word}"));
        }
    }
    hits
}

#[test]
fn documents_do_not_speak_of_the_development_process() {
    let mut found = Vec::new();
    for doc in user_docs() {
        for (n, line) in read(&doc).lines().enumerate() {
            for hit in process_talk(line) {
                found.push(format!("{}:{}: \"{hit}\": {line}", doc.display(), n + 1));
            }
        }
    }
    assert!(found.is_empty(), "{}", found.join("\n"));
}

#[test]
fn process_talk_patterns() {
    assert_eq!(process_talk("as the issue asks").len(), 1);
    assert_eq!(process_talk("Issue 6's check").len(), 1);
    assert_eq!(process_talk("the previous session's tables").len(), 1);
    assert_eq!(
        process_talk("a copy of the project lead's fixtures").len(),
        1
    );
    assert!(process_talk("a dual-issue Cortex-M7").is_empty());
    assert!(process_talk("seconds of training so far (all training sessions)").is_empty());
    assert!(process_talk("this leads to; lead-free; misleading").is_empty());
    assert!(process_talk("tissue, sessional").is_empty());
}

/// The command lines of the README's ```` ```sh runnable ```` blocks (comments
/// and blank lines dropped; a trailing `\` joins lines).
fn runnable_commands(readme: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut inside = false;
    let mut cur = String::new();
    for line in readme.lines() {
        let t = line.trim();
        if t.starts_with("```") {
            inside = !inside
                && t.trim_start_matches('`')
                    .split_whitespace()
                    .eq(["sh", "runnable"]);
            continue;
        }
        if !inside || (cur.is_empty() && (t.is_empty() || t.starts_with('#'))) {
            continue;
        }
        if let Some(head) = t.strip_suffix('\\') {
            cur.push_str(head.trim_end());
            cur.push(' ');
        } else {
            cur.push_str(t);
            out.push(std::mem::take(&mut cur));
        }
    }
    out
}

/// A scratch folder whose top-level entries link to the repository's, so that
/// commands read the shipped files and write their outputs elsewhere.
fn scratch_mirror() -> PathBuf {
    let root = root();
    let dir = std::env::temp_dir().join(format!("sfcomp-readme-{}", std::process::id()));
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).expect("scratch folder");
    for entry in fs::read_dir(&root)
        .expect("repository root")
        .filter_map(Result::ok)
    {
        let name = entry.file_name();
        let name_str = name.to_string_lossy();
        if SKIP_DIRS.contains(&name_str.as_ref()) {
            continue;
        }
        #[cfg(unix)]
        std::os::unix::fs::symlink(entry.path(), dir.join(&name)).expect("symlink");
        #[cfg(not(unix))]
        let _ = name;
    }
    dir
}

#[test]
fn readme_runnable_commands_run() {
    let commands = runnable_commands(&read(Path::new("README.md")));
    assert!(
        commands.len() >= 5,
        "the README has no runnable blocks (```sh runnable): {commands:?}"
    );
    let bins = bin_dir();
    let scratch = scratch_mirror();
    let path = std::env::join_paths(std::iter::once(bins.clone()).chain(std::env::split_paths(
        &std::env::var_os("PATH").unwrap_or_default(),
    )))
    .expect("PATH");
    let mut failures = Vec::new();
    for cmd in &commands {
        let out = Command::new("bash")
            .args(["-euo", "pipefail", "-c", cmd])
            .current_dir(&scratch)
            .env("PATH", &path)
            .output()
            .expect("run bash");
        if !out.status.success() {
            failures.push(format!(
                "`{cmd}` exited with {}:\n{}{}",
                out.status,
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            ));
        }
    }
    let _ = fs::remove_dir_all(&scratch);
    assert!(
        failures.is_empty(),
        "README commands failed (binaries from {}):\n{}",
        bins.display(),
        failures.join("\n")
    );
}

/// `(status, meaning)` of the rows of an exit-status table: `docs/exit-status.txt`'s
/// `  2    meaning` lines, or the first two cells of a Markdown table's rows.
fn exit_rows(lines: impl Iterator<Item = String>) -> Vec<(String, String)> {
    lines
        .map(|l| {
            let l = l.trim();
            let (status, meaning) = match l.strip_prefix('|') {
                Some(cells) => {
                    let mut c = cells.split('|');
                    (c.next().unwrap_or(""), c.next().unwrap_or(""))
                }
                None => l.split_once(char::is_whitespace).unwrap_or((l, "")),
            };
            (status.trim().to_owned(), meaning.trim().to_owned())
        })
        .collect()
}

/// One exit-status table: `docs/exit-status.txt` is what `sfcomp --help` and
/// `sfcomp-firmware-sim --help` print, and the README's table gives the same
/// meaning to the same status.
#[test]
fn one_exit_table_in_the_readme_and_both_helps() {
    let file = read(Path::new("docs/exit-status.txt"));
    let table = file.trim_end();
    let rows = exit_rows(table.lines().skip(1).map(str::to_owned));
    let statuses: Vec<&str> = rows.iter().map(|(s, _)| s.as_str()).collect();
    assert_eq!(statuses, ["0", "1", "2", "3", "130", "143"], "{table}");
    let readme = read(Path::new("README.md"));
    let section = readme
        .split("### Exit status")
        .nth(1)
        .expect("the README has a section `### Exit status`");
    let readme_rows = exit_rows(
        section
            .lines()
            .skip_while(|l| !l.starts_with('|'))
            .take_while(|l| l.starts_with('|'))
            .skip(2)
            .map(str::to_owned),
    );
    assert_eq!(
        readme_rows, rows,
        "the README's exit-status table (status, meaning) differs from docs/exit-status.txt"
    );
    let bins = bin_dir();
    for bin in ["sfcomp", "sfcomp-firmware-sim"] {
        let out = Command::new(bins.join(bin))
            .arg("--help")
            .output()
            .expect("run --help");
        assert!(out.status.success(), "{bin} --help");
        let help = String::from_utf8_lossy(&out.stdout);
        assert!(
            help.contains(table),
            "`{bin} --help` does not end with docs/exit-status.txt's table:\n{help}"
        );
    }
}

#[test]
fn runnable_block_parsing() {
    let md = "```sh\nnot me\n```\n```sh runnable\n# comment\n\na --b \\\n  c\nd\n```\ne\n";
    assert_eq!(runnable_commands(md), ["a --b c", "d"]);
    assert_eq!(
        repo_paths("see `docs/method.md`, and ./target/x and trainer/src/*.rs"),
        [
            (1, "docs/method.md".to_owned()),
            (1, "trainer/src/".to_owned())
        ]
    );
    assert!(repo_paths("firmware-sim/tests/cli.rs").len() == 1);
    assert_eq!(bare_file_name("model.sfc"), Some("model.sfc"));
    assert_eq!(bare_file_name("--json"), None);
    assert_eq!(bare_file_name("0.5"), None);
}
