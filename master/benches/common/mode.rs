//! How big a benchmark run is, and which of its sections run: shared by every bench
//! binary of the workspace (`envs/benches/env_steps.rs` includes this file by path).
//!
//! `cargo bench` passes `--bench`: the run is a benchmark, with the budgets its figures
//! were taken with. Anything else (`cargo test`, which builds and runs the benches too
//! because their targets say `test = true`, or the binary started by hand) is a smoke
//! run: the same code paths with budgets small enough for the test suite, so a bench
//! whose command is in the docs cannot rot unnoticed. `POMS_BENCH_SMOKE=1` asks for a
//! smoke run under `cargo bench` as well. A smoke run's figures are not benchmarks.
//!
//! Under `cargo test` the arguments after `--` are libtest's (`cargo test -- refit_file`
//! to run a few unit tests), not the bench's: each bench is then one test, named after
//! itself, that runs when libtest would run a test of that name and is skipped otherwise,
//! so a name filter neither fails a bench nor is read as its argument.

#![allow(dead_code)] // each bench uses the part it needs

/// Benchmark budgets or smoke budgets.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    Bench,
    Smoke,
}

impl Mode {
    /// The mode of this process (see the module docs).
    pub fn detect() -> Mode {
        if under_cargo_test() {
            let (name, args) = (env!("CARGO_CRATE_NAME"), args());
            let selected = libtest_selects(name, &args);
            if args.iter().any(|a| a == "--list") {
                if selected {
                    println!("{name}: test");
                }
                std::process::exit(0);
            }
            if !selected {
                println!("smoke run `{name}` not selected by the test filter");
                std::process::exit(0);
            }
        }
        let smoke_asked = std::env::var("POMS_BENCH_SMOKE").is_ok_and(|v| v != "0");
        if started_by_cargo_bench() && !smoke_asked {
            Mode::Bench
        } else {
            eprintln!(
                "smoke run (tiny budgets, figures are not benchmarks): `cargo bench` runs the benchmark"
            );
            Mode::Smoke
        }
    }

    /// `bench` in a benchmark, `smoke` in a smoke run.
    pub fn pick<T>(self, bench: T, smoke: T) -> T {
        match self {
            Mode::Bench => bench,
            Mode::Smoke => smoke,
        }
    }
}

/// The positional arguments (flags such as cargo's `--bench` left out); none under
/// `cargo test`, whose arguments are libtest's.
pub fn positional_args() -> Vec<String> {
    if under_cargo_test() {
        return Vec::new();
    }
    args().into_iter().filter(|a| !a.starts_with('-')).collect()
}

fn args() -> Vec<String> {
    std::env::args().skip(1).collect()
}

/// Started by `cargo test`: cargo sets `CARGO_MANIFEST_DIR` for what it runs, and
/// `cargo bench` passes `--bench`. By hand, neither.
fn under_cargo_test() -> bool {
    std::env::var_os("CARGO_MANIFEST_DIR").is_some() && !started_by_cargo_bench()
}

/// `cargo bench` passes `--bench` to what it runs.
fn started_by_cargo_bench() -> bool {
    args().iter().any(|a| a == "--bench")
}

/// Whether libtest, given `args`, would run a test called `name`: no name filter or one
/// that `name` contains (`--exact`: equals), no `--skip` that it contains, and not only
/// the ignored tests. Flags that take a value have it skipped.
pub fn libtest_selects(name: &str, args: &[String]) -> bool {
    const VALUED: [&str; 5] = ["--test-threads", "--color", "--format", "--logfile", "-Z"];
    let (mut filters, mut skips) = (Vec::new(), Vec::new());
    let (mut exact, mut only_ignored) = (false, false);
    let mut rest = args.iter();
    while let Some(arg) = rest.next() {
        match arg.as_str() {
            "--exact" => exact = true,
            "--ignored" => only_ignored = true,
            "--skip" => skips.extend(rest.next()),
            flag if VALUED.contains(&flag) => {
                rest.next();
            }
            flag if flag.starts_with('-') => {}
            filter => filters.push(filter),
        }
    }
    let matches = |pattern: &str| {
        if exact {
            name == pattern
        } else {
            name.contains(pattern)
        }
    };
    !only_ignored
        && (filters.is_empty() || filters.iter().any(|f| matches(f)))
        && !skips.iter().any(|s| matches(s))
}

/// The sections to run: the ones named on the command line, or all of `known` when none
/// is. An unknown name exits with status 2 and the list of known ones.
pub fn sections(known: &[&'static str]) -> Vec<&'static str> {
    let asked = positional_args();
    if asked.is_empty() {
        return known.to_vec();
    }
    let mut chosen = Vec::new();
    for name in &asked {
        match known.iter().find(|k| **k == name.as_str()) {
            Some(k) => chosen.push(*k),
            None => {
                eprintln!(
                    "unknown section `{name}`: the sections are {}",
                    known.join(", ")
                );
                std::process::exit(2);
            }
        }
    }
    chosen
}

/// A numeric knob from the environment (`POMS_BENCH_*`), else `default`. A value that is
/// set but not a number exits with status 2 rather than being ignored.
pub fn env_usize(name: &str, default: usize) -> usize {
    knob(name, default).unwrap_or_else(|problem| {
        eprintln!("{problem}");
        std::process::exit(2);
    })
}

/// The environment knob `name` parsed as a `T`, or `default` when unset; an error naming
/// the knob and its value when it does not parse.
pub fn knob<T: std::str::FromStr>(name: &str, default: T) -> Result<T, String> {
    match std::env::var(name) {
        Err(_) => Ok(default),
        Ok(value) => value
            .parse()
            .map_err(|_| format!("{name}={value} does not parse")),
    }
}
