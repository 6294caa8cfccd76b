//! Every flag the docs name exists: wherever README.md or docs/*.md write a `poms-master`
//! subcommand or `poms-worker` with flags — a shell-block line, or an inline code span
//! such as `serve --verify-share S` — each `--flag` is one that command's `--help` lists.
//! `doc_commands` runs the shell blocks; this catches the mentions in prose, which nothing
//! runs, when a flag is renamed or removed.

use std::collections::BTreeMap;
use std::process::Command;

use poms_tests::{binary, docs_pages, workspace_root};

const SUBCOMMANDS: [&str; 14] = [
    "run", "serve", "submit", "watch", "status", "list", "cancel", "sweep", "report", "keep",
    "replay", "lineage", "render", "health",
];

/// One mention: the command (`poms-master SUB` or `poms-worker`) and the flags after it.
#[derive(Debug, PartialEq)]
struct Mention {
    at: String,
    command: String,
    flags: Vec<String>,
}

/// The flag mentions of one text (a code span or a shell line).
fn mentions_in(at: &str, text: &str) -> Vec<Mention> {
    let words: Vec<&str> = text.split_whitespace().collect();
    let mut out = Vec::new();
    for (i, word) in words.iter().enumerate() {
        let (command, rest) = if *word == "poms-worker" {
            ("poms-worker".to_owned(), &words[i + 1..])
        } else if let Some(sub) = SUBCOMMANDS.iter().find(|s| *s == word) {
            // `poms-master SUB`, or `SUB --flag` at the start of a span.
            let after_binary = i > 0 && words[i - 1].ends_with("poms-master");
            let opens_span = i == 0 && words.get(1).is_some_and(|w| w.starts_with("--"));
            let after_cargo_dashes =
                i > 0 && words[i - 1] == "--" && text.contains("-p poms-master");
            if !(after_binary || opens_span || after_cargo_dashes) {
                continue;
            }
            (format!("poms-master {sub}"), &words[i + 1..])
        } else {
            continue;
        };
        // The command's own words: up to a shell separator.
        let flags = rest
            .iter()
            .take_while(|w| !matches!(**w, "&&" | "||" | "|" | ";" | ">" | "2>&1"))
            .filter_map(|w| flag_of(w))
            .collect();
        out.push(Mention {
            at: at.to_owned(),
            command,
            flags,
        });
    }
    out
}

/// `--name` of a word such as `--name`, `[--name`, `--name=V` or `--name]`.
fn flag_of(word: &str) -> Option<String> {
    let word = word.trim_start_matches('[');
    let name = word.strip_prefix("--")?;
    let name: String = name
        .chars()
        .take_while(|c| c.is_ascii_alphanumeric() || *c == '-')
        .collect();
    (!name.is_empty()).then(|| format!("--{name}"))
}

/// The mentions of a Markdown page: its shell-block lines and its inline code spans.
fn mentions_of_page(page: &str, markdown: &str) -> Vec<Mention> {
    let mut out = Vec::new();
    let mut block: Option<bool> = None;
    for (index, line) in markdown.lines().enumerate() {
        let at = format!("{page}:{}", index + 1);
        if let Some(info) = line.trim_start().strip_prefix("```") {
            block = match block {
                Some(_) => None,
                None => Some(matches!(info.trim(), "sh" | "bash" | "shell" | "console")),
            };
            continue;
        }
        match block {
            Some(true) => out.extend(mentions_in(&at, line.split(" #").next().unwrap_or(line))),
            Some(false) => {}
            None => {
                for span in line.split('`').skip(1).step_by(2) {
                    out.extend(mentions_in(&at, span));
                }
            }
        }
    }
    out
}

/// The `--help` text of `command` (`poms-master SUB` or `poms-worker`).
fn help_of(command: &str) -> String {
    let mut words = command.split(' ');
    let bin = binary(words.next().expect("a binary"));
    let output = Command::new(&bin)
        .args(words)
        .arg("--help")
        .output()
        .unwrap_or_else(|e| panic!("{}: {e}", bin.display()));
    assert!(output.status.success(), "`{command} --help` failed");
    String::from_utf8_lossy(&output.stdout).into_owned()
}

fn lists_flag(help: &str, flag: &str) -> bool {
    help.split(|c: char| !(c.is_ascii_alphanumeric() || c == '-'))
        .any(|word| word == flag)
}

#[test]
fn every_flag_the_docs_name_exists() {
    let root = workspace_root();
    let mut mentions = Vec::new();
    for page in docs_pages(&root) {
        let text = std::fs::read_to_string(root.join(&page)).expect("a readable page");
        mentions.extend(mentions_of_page(&page.display().to_string(), &text));
    }
    let flagged = mentions.iter().filter(|m| !m.flags.is_empty()).count();
    assert!(
        flagged >= 30,
        "the docs name flags; found only {flagged} mentions with flags"
    );
    let mut helps: BTreeMap<String, String> = BTreeMap::new();
    let mut problems = Vec::new();
    for mention in &mentions {
        let help = helps
            .entry(mention.command.clone())
            .or_insert_with(|| help_of(&mention.command));
        for flag in &mention.flags {
            if !lists_flag(help, flag) {
                problems.push(format!(
                    "{}: `{} {flag}`: no such flag in `{} --help`",
                    mention.at, mention.command, mention.command
                ));
            }
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

#[test]
fn mentions_are_read_from_spans_and_shell_lines() {
    let page = "Use `serve --verify-share S` or `poms-master run --resume DIR`.\n\
                ```sh\n\
                cargo run --release -p poms-master -- sweep --seeds 1..5 --out x && ls --all\n\
                poms-worker --master http://M:1 --token \"$T\"   # a worker\n\
                ```\n\
                `run` alone, and `the run --quiet` in prose, are not mentions.\n";
    let found: Vec<(String, Vec<String>)> = mentions_of_page("p.md", page)
        .into_iter()
        .map(|m| (m.command, m.flags))
        .collect();
    let s = |v: &[&str]| v.iter().map(|x| (*x).to_owned()).collect::<Vec<_>>();
    assert_eq!(
        found,
        vec![
            ("poms-master serve".to_owned(), s(&["--verify-share"])),
            ("poms-master run".to_owned(), s(&["--resume"])),
            ("poms-master sweep".to_owned(), s(&["--seeds", "--out"])),
            ("poms-worker".to_owned(), s(&["--master", "--token"])),
        ]
    );
}

#[test]
fn a_flag_is_a_whole_word_of_the_help() {
    let help = "  --verify-share <S>\n  --max-memory-mib <M>\n";
    assert!(lists_flag(help, "--verify-share"));
    assert!(!lists_flag(help, "--verify"));
    assert!(!lists_flag(help, "--max-memory"));
}
