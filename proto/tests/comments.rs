//! The protos are documented for generated clients: every service, rpc, message, enum,
//! oneof, field and enum value of `poms/**/*.proto` has a comment, which protoc hands to
//! the generators (prost's Rust docs, Go, Java, ...).
//!
//! The check is a small line-based reader, not a protobuf parser; it relies on the layout
//! our files keep (and `protoc` enforces nothing of the kind): one declaration per line,
//! `{` on the line that opens a block, `//` comments only. An element counts as documented
//! when the line directly above it is a `//` comment, or when it has a `//` comment at the
//! end of its own line: the two places protoc attaches a comment to an element (a comment
//! with a blank line under it is "detached" and reaches no generated code).

use std::path::{Path, PathBuf};

/// The kind of block a line sits in; decides what a `;`-terminated line declares.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Block {
    /// Top level of a file: `syntax`, `package`, `import`, `option` need no comment.
    File,
    /// A message or a oneof: its `;` lines are fields.
    Message,
    /// An enum: its `;` lines are values.
    Enum,
    /// A service: its `;` lines are rpcs (caught by their keyword).
    Service,
    /// Anything else with braces (an rpc's or a field's options): nothing to check inside.
    Other,
}

/// An element without a comment: where it is and what it declares.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Offender {
    /// 1-based line number.
    line: usize,
    /// What the line declares, e.g. "field `uint32 batches = 1;` in message Credit".
    element: String,
}

/// Splits a line into its code and whether it ends in a `//` comment (a `//` inside a
/// string literal, as in an option's value, is not one).
fn split_comment(line: &str) -> (&str, bool) {
    let mut in_string = false;
    for (i, c) in line.char_indices() {
        match c {
            '"' => in_string = !in_string,
            '/' if !in_string && line[i..].starts_with("//") => {
                return (line[..i].trim(), true);
            }
            _ => {}
        }
    }
    (line.trim(), false)
}

/// The name after a declaration keyword: `message Credit {` gives `Credit`, `rpc
/// Join(stream WorkerMessage) ...` gives `Join`.
fn declared_name(code: &str) -> &str {
    let after_keyword = code.split_whitespace().nth(1).unwrap_or("?");
    after_keyword
        .split(['{', '(', ';'])
        .next()
        .unwrap_or(after_keyword)
}

/// Every element of one `.proto` file's `text` that has no comment, in file order.
fn uncommented(text: &str) -> Vec<Offender> {
    let mut offenders = Vec::new();
    // Open blocks, innermost last, with the name of the message/enum/service they belong to.
    let mut blocks: Vec<(Block, String)> = vec![(Block::File, String::new())];
    // Whether the line above is a `//` comment line.
    let mut comment_above = false;
    // Whether the previous code line left a statement unfinished (its continuation lines
    // are not declarations of their own).
    let mut continuing = false;
    for (index, line) in text.lines().enumerate() {
        let (code, trailing_comment) = split_comment(line);
        if code.is_empty() {
            // A comment line, or a blank line (which detaches the comment above it).
            comment_above = trailing_comment;
            continue;
        }
        let (block, owner) = blocks
            .last()
            .cloned()
            .unwrap_or((Block::File, String::new()));
        let keyword = code.split_whitespace().next().unwrap_or("");
        // What this line declares, if it is an element that needs a comment.
        let element = if continuing || keyword.starts_with('}') {
            None
        } else {
            match keyword {
                "service" | "rpc" | "message" | "enum" | "oneof" => {
                    Some(format!("{keyword} {}", declared_name(code)))
                }
                // Not elements of their own (`option` may stand at any level).
                "syntax" | "package" | "import" | "option" | "reserved" | "extensions" => None,
                _ => match block {
                    Block::Message => Some(format!("field `{code}` in {owner}")),
                    Block::Enum => Some(format!("value `{code}` in {owner}")),
                    Block::File | Block::Service | Block::Other => None,
                },
            }
        };
        if let Some(element) = element
            && !(comment_above || trailing_comment)
        {
            offenders.push(Offender {
                line: index + 1,
                element,
            });
        }
        // Blocks opened and closed on this line, in order (`message Heartbeat {}` does
        // both).
        for c in code.chars() {
            match c {
                '{' => {
                    let opened = match keyword {
                        "message" | "oneof" => Block::Message,
                        "enum" => Block::Enum,
                        "service" => Block::Service,
                        _ => Block::Other,
                    };
                    let name = match keyword {
                        "message" | "enum" | "service" | "oneof" => {
                            format!("{keyword} {}", declared_name(code))
                        }
                        _ => owner.clone(),
                    };
                    blocks.push((opened, name));
                }
                '}' => {
                    blocks.pop();
                }
                _ => {}
            }
        }
        continuing = !(code.ends_with(';') || code.ends_with('{') || code.ends_with('}'));
        comment_above = false;
    }
    offenders
}

/// Every `.proto` file under `dir`, sorted, recursively.
fn proto_files(dir: &Path) -> Vec<PathBuf> {
    let mut files = Vec::new();
    let entries = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("reading {}: {e}", dir.display()))
        .map(|entry| entry.expect("a directory entry").path());
    for path in entries {
        if path.is_dir() {
            files.extend(proto_files(&path));
        } else if path.extension().is_some_and(|ext| ext == "proto") {
            files.push(path);
        }
    }
    files.sort();
    files
}

#[test]
fn every_proto_element_has_a_comment() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("poms");
    let files = proto_files(&root);
    assert!(
        files.len() >= 5,
        "found only {files:?} under {}",
        root.display()
    );
    let mut report = Vec::new();
    for file in &files {
        let text = std::fs::read_to_string(file)
            .unwrap_or_else(|e| panic!("reading {}: {e}", file.display()));
        let shown = file
            .strip_prefix(env!("CARGO_MANIFEST_DIR"))
            .unwrap_or(file);
        for offender in uncommented(&text) {
            report.push(format!(
                "{}:{}: {} has no comment",
                shown.display(),
                offender.line,
                offender.element
            ));
        }
    }
    assert!(
        report.is_empty(),
        "{} proto elements lack a `//` comment directly above them (or at the end of their \
         line), which generated clients would show as their documentation:\n{}",
        report.len(),
        report.join("\n")
    );
}

#[test]
fn the_checker_finds_every_uncommented_element_and_accepts_both_comment_places() {
    let text = r#"// File header: detached from what follows by the blank line.
syntax = "proto3";
package x.v1;
option go_package = "example.com/x//v1";

service S {
  rpc A(M) returns (M);
  // Documented.
  rpc B(M) returns (M) {
    option deprecated = true;
  }
}

// Documented.
message M {
  uint32 plain = 1;
  // Documented.
  uint32 documented = 2;
  uint32 trailing = 3; // Documented at the end of its line.

  // Detached by the blank line below.

  repeated string detached = 4;
  message Nested {
    map<string, uint32> counts = 1;
  }
  oneof kind {
    M m = 5;
    // Documented.
    string s = 6;
  }
  reserved 7;
}

message Empty {}

enum E {
  E_UNSPECIFIED = 0;
  // Documented.
  E_ONE = 1;
}
"#;
    let found: Vec<(usize, String)> = uncommented(text)
        .into_iter()
        .map(|o| (o.line, o.element))
        .collect();
    let expected: Vec<(usize, String)> = [
        (6, "service S"),
        (7, "rpc A"),
        (16, "field `uint32 plain = 1;` in message M"),
        (23, "field `repeated string detached = 4;` in message M"),
        (24, "message Nested"),
        (
            25,
            "field `map<string, uint32> counts = 1;` in message Nested",
        ),
        (27, "oneof kind"),
        (28, "field `M m = 5;` in oneof kind"),
        (35, "message Empty"),
        (37, "enum E"),
        (38, "value `E_UNSPECIFIED = 0;` in enum E"),
    ]
    .into_iter()
    .map(|(line, element)| (line, element.to_owned()))
    .collect();
    assert_eq!(found, expected);
}
