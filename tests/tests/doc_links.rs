//! Every relative link of the docs resolves: `[text](path)` and `[text](path#anchor)` in
//! README.md, docs/*.md and clients/python/README.md name a file or folder of the
//! repository, and an anchor names a heading of the page it points to (GitHub's heading
//! ids: lower case, punctuation dropped, spaces as hyphens, `-1`, `-2` for repeats).
//! Links with a scheme (`https:`, `mailto:`) are not followed.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use poms_tests::{docs_pages, workspace_root};

/// GitHub's id for a heading's text.
fn heading_id(text: &str) -> String {
    text.trim()
        .to_lowercase()
        .chars()
        .filter(|c| c.is_alphanumeric() || *c == ' ' || *c == '-' || *c == '_')
        .map(|c| if c == ' ' { '-' } else { c })
        .collect()
}

/// The heading ids of a Markdown page (headings inside code fences left out).
fn heading_ids(markdown: &str) -> BTreeSet<String> {
    let mut ids = BTreeSet::new();
    let mut in_fence = false;
    for line in markdown.lines() {
        if line.trim_start().starts_with("```") {
            in_fence = !in_fence;
            continue;
        }
        if in_fence {
            continue;
        }
        let hashes = line.chars().take_while(|c| *c == '#').count();
        if hashes == 0 || hashes > 6 || !line[hashes..].starts_with(' ') {
            continue;
        }
        let base = heading_id(&line[hashes..]);
        let mut id = base.clone();
        let mut n = 0;
        while ids.contains(&id) {
            n += 1;
            id = format!("{base}-{n}");
        }
        ids.insert(id);
    }
    ids
}

/// The targets of the inline links `[text](target)` of a page, with their line numbers
/// (code fences and code spans left out).
fn link_targets(markdown: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    let mut in_fence = false;
    for (index, line) in markdown.lines().enumerate() {
        if line.trim_start().starts_with("```") {
            in_fence = !in_fence;
            continue;
        }
        if in_fence {
            continue;
        }
        // Outside code spans only: the even pieces between backticks.
        for prose in line.split('`').step_by(2) {
            let mut rest = prose;
            while let Some(at) = rest.find("](") {
                let after = &rest[at + 2..];
                let Some(end) = after.find(')') else { break };
                let target = after[..end].split_whitespace().next().unwrap_or_default();
                out.push((index + 1, target.to_owned()));
                rest = &after[end..];
            }
        }
    }
    out
}

fn pages(root: &Path) -> Vec<PathBuf> {
    let mut pages: Vec<PathBuf> = docs_pages(root).iter().map(|p| root.join(p)).collect();
    pages.push(root.join("clients/python/README.md"));
    pages
}

/// What is wrong with the links of one page.
fn problems_of(page: &Path, root: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(page).unwrap_or_else(|e| panic!("{}: {e}", page.display()));
    let name = page
        .strip_prefix(root)
        .unwrap_or(page)
        .display()
        .to_string();
    let dir = page.parent().expect("a page lives in a folder");
    let mut problems = Vec::new();
    for (line, target) in link_targets(&text) {
        if target.is_empty() || target.contains("://") || target.starts_with("mailto:") {
            continue;
        }
        let (path, anchor) = match target.split_once('#') {
            Some((path, anchor)) => (path, Some(anchor)),
            None => (target.as_str(), None),
        };
        let file = if path.is_empty() {
            page.to_path_buf()
        } else {
            dir.join(path)
        };
        if !file.exists() {
            problems.push(format!("{name}:{line}: `{target}`: no {}", file.display()));
            continue;
        }
        if let Some(anchor) = anchor {
            let ids = std::fs::read_to_string(&file)
                .map(|t| heading_ids(&t))
                .unwrap_or_default();
            if !ids.contains(anchor) {
                problems.push(format!(
                    "{name}:{line}: `{target}`: no heading `{anchor}` in {} (its ids: {})",
                    file.display(),
                    ids.iter().cloned().collect::<Vec<_>>().join(", ")
                ));
            }
        }
    }
    problems
}

#[test]
fn every_relative_link_resolves() {
    let root = workspace_root();
    let links: usize = pages(&root)
        .iter()
        .map(|page| link_targets(&std::fs::read_to_string(page).unwrap_or_default()).len())
        .sum();
    assert!(
        links >= 20,
        "the docs link to each other; found only {links} links"
    );
    let problems: Vec<String> = pages(&root)
        .iter()
        .flat_map(|page| problems_of(page, &root))
        .collect();
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

#[test]
fn heading_ids_follow_github() {
    let ids = heading_ids(
        "# Set-up: two commands\n## σ_Θ: variance\n```sh\n# not a heading\n```\n### Set-up: two commands\n\
         ## The image, for real: `deploy/e2e.sh`\n",
    );
    let expected: BTreeSet<String> = [
        "set-up-two-commands",
        "σ_θ-variance",
        "set-up-two-commands-1",
        "the-image-for-real-deploye2esh",
    ]
    .into_iter()
    .map(str::to_owned)
    .collect();
    assert_eq!(ids, expected);
}

#[test]
fn a_broken_link_is_a_problem() {
    let root = workspace_root();
    let dir = std::env::temp_dir().join(format!("poms-doc-links-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let page = dir.join("page.md");
    std::fs::write(
        &page,
        "# Title\n[ok](#title) [gone](missing.md) [bad anchor](#nope) `[code](span.md)` [web](https://x.invalid/y)\n",
    )
    .expect("write page");
    let problems = problems_of(&page, &root);
    std::fs::remove_dir_all(&dir).ok();
    assert_eq!(problems.len(), 2, "{problems:?}");
    assert!(problems[0].contains("missing.md"), "{problems:?}");
    assert!(problems[1].contains("no heading `nope`"), "{problems:?}");
}
