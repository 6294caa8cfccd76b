//! Every `cargo bench` command in the docs works: the bench target it names exists in the
//! package it names and is one the test command runs, and every section it passes and
//! every `POMS_BENCH_*` knob it sets is one the bench reads.
//!
//! The test command runs the benches themselves: each `[[bench]]` target says
//! `test = true`, so `cargo test --release --workspace` builds it and runs it without
//! cargo bench's `--bench` flag, which the benches take as a smoke run (every section,
//! tiny budgets; `master/benches/common/mode.rs`). So a bench that no longer builds or
//! runs fails the suite, and this test ties the docs' commands to those benches.
//!
//! Commands are read from README.md and docs/*.md, from inline code spans and from shell
//! blocks alike. In `[-- a|b|c]` each alternative is a section; UPPER-CASE words are
//! placeholders and `...` a repetition, neither checked.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use poms_tests::{docs_pages, workspace_root};

/// The bench-mode helper every bench includes by path.
const MODE_HELPER: &str = "master/benches/common/mode.rs";

/// One `cargo bench` command as a docs page has it.
#[derive(Debug, Clone, PartialEq)]
struct BenchCommand {
    page: String,
    line: usize,
    package: Option<String>,
    bench: Option<String>,
    /// Positional arguments after `--`, alternatives split.
    sections: Vec<String>,
    /// `POMS_BENCH_*` variables set before the command.
    knobs: Vec<String>,
}

/// A bench target of a workspace package.
#[derive(Debug)]
struct BenchTarget {
    source: PathBuf,
    runs_in_tests: bool,
}

/// The `cargo bench` commands of one Markdown page.
fn extract(page: &str, markdown: &str) -> Vec<BenchCommand> {
    let mut out = Vec::new();
    let mut in_block = false;
    for (index, line) in markdown.lines().enumerate() {
        if line.trim_start().starts_with("```") {
            in_block = !in_block;
            continue;
        }
        // A block's lines whole; elsewhere the code spans (odd pieces between backticks).
        let fragments: Vec<&str> = if in_block {
            vec![line]
        } else {
            line.split('`').skip(1).step_by(2).collect()
        };
        for fragment in fragments {
            // `cargo build ... && cargo bench ...`: the part from `cargo bench` on, with
            // the variables set just before it.
            for part in fragment.split("&&") {
                if let Some(command) = parse(part) {
                    out.push(BenchCommand {
                        page: page.to_owned(),
                        line: index + 1,
                        ..command
                    });
                }
            }
        }
    }
    out
}

fn parse(part: &str) -> Option<BenchCommand> {
    let words: Vec<&str> = part.split_whitespace().collect();
    let at = words
        .windows(2)
        .position(|w| w[0] == "cargo" && w[1] == "bench")?;
    let knobs = words[..at]
        .iter()
        .filter_map(|w| w.split_once('=').map(|(name, _)| name))
        .filter(|name| name.starts_with("POMS_BENCH_"))
        .map(str::to_owned)
        .collect();
    let rest = &words[at + 2..];
    if rest.is_empty() {
        return None; // the tool named (`cargo bench`), not a command
    }
    let value_of = |flag: &str| {
        rest.windows(2)
            .find(|w| w[0] == flag)
            .map(|w| w[1].to_owned())
    };
    let sections = match rest.iter().position(|w| w.trim_start_matches('[') == "--") {
        None => Vec::new(),
        Some(dash) => rest[dash + 1..]
            .iter()
            .flat_map(|w| w.trim_matches(|c| c == '[' || c == ']').split('|'))
            .filter(|w| !w.is_empty() && *w != "..." && !is_placeholder(w))
            .map(str::to_owned)
            .collect(),
    };
    Some(BenchCommand {
        page: String::new(),
        line: 0,
        package: value_of("-p"),
        bench: value_of("--bench"),
        sections,
        knobs,
    })
}

fn is_placeholder(word: &str) -> bool {
    word.chars().any(|c| c.is_ascii_uppercase())
        && word
            .chars()
            .all(|c| c.is_ascii_uppercase() || c == '_' || c.is_ascii_digit())
}

/// Bench targets by package name, from the workspace members' Cargo.toml files.
fn bench_targets(root: &Path) -> BTreeMap<String, BTreeMap<String, BenchTarget>> {
    let mut packages = BTreeMap::new();
    for member in ["proto", "envs", "master", "worker", "tests"] {
        let dir = root.join(member);
        let manifest = std::fs::read_to_string(dir.join("Cargo.toml"))
            .unwrap_or_else(|e| panic!("{member}/Cargo.toml: {e}"));
        let mut name = None;
        let mut benches = BTreeMap::new();
        let mut section = String::new();
        let mut current: Option<(String, bool)> = None;
        let mut finish = |current: &mut Option<(String, bool)>| {
            if let Some((bench, runs_in_tests)) = current.take() {
                let source = dir.join("benches").join(format!("{bench}.rs"));
                benches.insert(
                    bench,
                    BenchTarget {
                        source,
                        runs_in_tests,
                    },
                );
            }
        };
        for line in manifest.lines().map(str::trim) {
            if line.starts_with('[') {
                finish(&mut current);
                section = line.to_owned();
                if section == "[[bench]]" {
                    current = Some((String::new(), false));
                }
                continue;
            }
            let Some((key, value)) = line.split_once('=') else {
                continue;
            };
            let (key, value) = (key.trim(), value.trim().trim_matches('"'));
            if section == "[package]" && key == "name" {
                name = Some(value.to_owned());
            }
            if let Some((bench, runs_in_tests)) = current.as_mut() {
                match key {
                    "name" => *bench = value.to_owned(),
                    "test" => *runs_in_tests = value == "true",
                    _ => {}
                }
            }
        }
        finish(&mut current);
        let name = name.unwrap_or_else(|| panic!("{member}/Cargo.toml has no package name"));
        packages.insert(name, benches);
    }
    packages
}

/// What is wrong with one command against the workspace's bench targets.
fn problems_of(
    command: &BenchCommand,
    targets: &BTreeMap<String, BTreeMap<String, BenchTarget>>,
) -> Vec<String> {
    let at = format!("{}:{}", command.page, command.line);
    let (Some(package), Some(bench)) = (&command.package, &command.bench) else {
        return vec![format!(
            "{at}: a `cargo bench` command names its package (-p) and bench (--bench)"
        )];
    };
    let Some(benches) = targets.get(package) else {
        return vec![format!("{at}: no workspace package `{package}`")];
    };
    let Some(target) = benches.get(bench) else {
        let known: Vec<&str> = benches.keys().map(String::as_str).collect();
        return vec![format!(
            "{at}: package `{package}` has no bench `{bench}` (it has: {})",
            known.join(", ")
        )];
    };
    let mut problems = Vec::new();
    if !target.runs_in_tests {
        problems.push(format!(
            "{at}: bench `{bench}` lacks `test = true` in {package}'s Cargo.toml, so the test command does not run it"
        ));
    }
    // The bench's own source and the mode helper every bench includes (POMS_BENCH_SMOKE).
    let read = |path: &Path| {
        std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
    };
    let source = read(&target.source) + &read(&workspace_root().join(MODE_HELPER));
    for section in &command.sections {
        if !source.contains(&format!("\"{section}\"")) {
            problems.push(format!(
                "{at}: bench `{bench}` has no section `{section}` (no \"{section}\" in {})",
                target.source.display()
            ));
        }
    }
    for knob in &command.knobs {
        if !source.contains(&format!("\"{knob}\"")) {
            problems.push(format!(
                "{at}: bench `{bench}` does not read {knob} (no \"{knob}\" in {})",
                target.source.display()
            ));
        }
    }
    problems
}

#[test]
fn every_docs_bench_command_names_a_bench_the_tests_run() {
    let root = workspace_root();
    let targets = bench_targets(&root);
    let mut commands = Vec::new();
    for page in docs_pages(&root) {
        let text = std::fs::read_to_string(root.join(&page)).expect("a readable page");
        commands.extend(extract(&page.display().to_string(), &text));
    }
    assert!(
        commands.len() >= 4,
        "the docs hold at least the four bench commands of docs/benchmarks.md; found {commands:?}"
    );
    let problems: Vec<String> = commands
        .iter()
        .flat_map(|c| problems_of(c, &targets))
        .collect();
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

#[test]
fn every_bench_target_runs_in_the_tests() {
    let targets = bench_targets(&workspace_root());
    let count: usize = targets.values().map(BTreeMap::len).sum();
    assert!(count >= 4, "the workspace has its benches: {targets:?}");
    for (package, benches) in &targets {
        for (bench, target) in benches {
            assert!(
                target.runs_in_tests,
                "{package}: bench `{bench}` needs `test = true` so the test command smoke-runs it"
            );
            let source = std::fs::read_to_string(&target.source)
                .unwrap_or_else(|e| panic!("{}: {e}", target.source.display()));
            assert!(
                source.contains("common/mode.rs\"]"),
                "{package}: bench `{bench}` includes {MODE_HELPER}, so a test run is a smoke run"
            );
        }
    }
}

#[test]
fn commands_are_read_with_their_sections_and_knobs() {
    let page = "| x | `POMS_BENCH_LOOPS=5 cargo bench -p poms-master --bench manifold -- loop` |\n\
                Run: `cargo build --release -p poms-worker && cargo bench -p poms-master --bench remote_vs_embedded [-- EVALS]`\n\
                `cargo bench -p poms-master --bench manifold [-- child|refit|steps]` and `cargo test`\n";
    let commands = extract("page.md", page);
    let summary: Vec<(usize, &str, Vec<&str>, Vec<&str>)> = commands
        .iter()
        .map(|c| {
            (
                c.line,
                c.bench.as_deref().unwrap_or(""),
                c.sections.iter().map(String::as_str).collect(),
                c.knobs.iter().map(String::as_str).collect(),
            )
        })
        .collect();
    assert_eq!(
        summary,
        vec![
            (1, "manifold", vec!["loop"], vec!["POMS_BENCH_LOOPS"]),
            (2, "remote_vs_embedded", vec![], vec![]),
            (3, "manifold", vec!["child", "refit", "steps"], vec![]),
        ]
    );
}

#[test]
fn an_unknown_section_or_knob_is_a_problem() {
    let targets = bench_targets(&workspace_root());
    let page = "`POMS_BENCH_NO_SUCH_KNOB=1 cargo bench -p poms-master --bench manifold -- schedule`\n\
                `cargo bench -p poms-master --bench no_such_bench`\n";
    let problems: Vec<String> = extract("page.md", page)
        .iter()
        .flat_map(|c| problems_of(c, &targets))
        .collect();
    assert_eq!(problems.len(), 3, "{problems:?}");
    assert!(
        problems[0].contains("no section `schedule`"),
        "{problems:?}"
    );
    assert!(
        problems[1].contains("POMS_BENCH_NO_SUCH_KNOB"),
        "{problems:?}"
    );
    assert!(
        problems[2].contains("no bench `no_such_bench`"),
        "{problems:?}"
    );
}
