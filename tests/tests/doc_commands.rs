//! Every command in the docs works: each command line of the shell blocks (```sh) of
//! `README.md` and `docs/*.md` is in [`TABLE`], which either runs it for real, here, or
//! names the test or script that covers it and why.
//!
//! Run for real: against the built `poms-master` and `poms-worker` (first on `PATH`), in
//! order, in one temporary folder that stands in for the reader's working directory (so
//! `results/quickstart` of one command is the folder a later one reads), through `sh -c`
//! as a reader's shell would. Each run entry lists its rewrites explicitly, as exact text
//! edits of the docs line: budgets shrunk (`--evals 20000` → a few hundred, `--seeds 1..5`
//! → `1..2`, a small `--initial-population`/`--batch-size`/`--iterations-per-loop`),
//! alternatives and `[optional]` parts spelled out one variant at a time, placeholders
//! filled in (`MASTER:50051` → the `serve` this test started on 127.0.0.1, `ID` → the id
//! an earlier `submit` printed, `results/X` → an earlier run, cell numbers → a filled
//! cell of that run's `archive.csv`, `S` → a seed). An edit that no longer matches its
//! docs line is a failure too: the docs changed and the table must follow. One rule is
//! general: `cargo run --release -p poms-master -- ` is the release `poms-master` binary
//! the test command has built. Every run checks its exit status and one meaningful thing
//! about its output (a line printed, a file written).
//!
//! `every_docs_command_is_in_the_table` fails when a docs page gains a command the table
//! does not know (or the table holds one no page has any more); `the_docs_commands_run`
//! fails when a command that is run fails.

use std::collections::{BTreeMap, BTreeSet};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::time::Instant;

use poms_tests::{WAIT, binary, docs_pages, temp_dir, workspace_root};
use serde::Deserialize;

// -------------------------------------------------------------------------------------
// The table

/// What the test does with one docs command.
#[derive(Debug)]
enum How {
    /// Run it for real, once per step (a line with alternatives has one step each).
    Run(&'static [Step]),
    /// Not run here (no container engine or cluster on the test machine, or it is the test
    /// command itself): the tests or scripts (paths in the repository) that cover it, why,
    /// and optionally a check made here of the names it uses.
    Covered {
        by: &'static [&'static str],
        why: &'static str,
        check: Option<NameCheck>,
    },
}

/// A check, made offline, of the names a covered command uses (services, resources).
type NameCheck = fn(&Path) -> Result<(), String>;

#[derive(Debug)]
struct Entry {
    /// The command as the docs have it (continuation lines joined, the comment cut,
    /// runs of blanks outside quotes made one space).
    doc: &'static str,
    how: How,
}

/// One run of a docs command.
#[derive(Debug, Clone, Copy)]
struct Step {
    /// Exact text edits of the docs line, in order; each must match.
    edits: &'static [(&'static str, &'static str)],
    mode: Mode,
    save: Save,
    expect: &'static [Expect],
    /// Makes what the reader is assumed to have (a file), in the folder, before the run.
    prepare: Option<fn(&Path)>,
}

#[derive(Debug, Clone, Copy)]
enum Mode {
    /// Runs to its end; must exit 0.
    Wait,
    /// Runs on (a server, a worker): started, then waited for until a stdout line holds
    /// this text; stopped when the test ends.
    Background(&'static str),
    /// Started, waited for until a stdout line holds this text, then killed with SIGKILL:
    /// the "crash" the next command recovers from.
    KillAfter(&'static str),
}

#[derive(Debug, Clone, Copy)]
enum Save {
    Nothing,
    /// The address (last word) of the ready line: later `{addr}`.
    Addr,
    /// The first stdout line, an experiment id: later `{id}`.
    Id,
    /// The value of this shell variable after the line ran: in the environment of every
    /// later command, as in the reader's shell session.
    Var(&'static str),
}

#[derive(Debug, Clone, Copy)]
enum Expect {
    /// Stdout (for background commands: the lines seen so far) contains this.
    Stdout(&'static str),
    /// A non-empty file, relative to the folder.
    File(&'static str),
    /// A file holding this text.
    FileHas(&'static str, &'static str),
    /// A PNG image.
    Png(&'static str),
    /// No such file (yet).
    Missing(&'static str),
    /// Anything else: given the context and stdout.
    Check(fn(&Ctx, &str) -> Result<(), String>),
}

const fn wait(edits: &'static [(&'static str, &'static str)], expect: &'static [Expect]) -> Step {
    Step {
        edits,
        mode: Mode::Wait,
        save: Save::Nothing,
        expect,
        prepare: None,
    }
}

impl Step {
    const fn mode(self, mode: Mode) -> Self {
        Self { mode, ..self }
    }
    const fn save(self, save: Save) -> Self {
        Self { save, ..self }
    }
    const fn prepare(self, prepare: fn(&Path)) -> Self {
        Self {
            prepare: Some(prepare),
            ..self
        }
    }
}

use Expect::{Check, File, FileHas, Missing, Png, Stdout};

/// Budget flags that make a run finish in about a second: an initial population of 100
/// and loops of 2 × 25 evaluations. With 150 evaluations the autoencoder methods refit
/// once, on a dozen to a few dozen elites: ~240 epochs at the `paper` schedule, 1-3 s.
macro_rules! small {
    ($evals:literal) => {
        concat!(
            "--evals ",
            $evals,
            " --initial-population 100 --batch-size 25 --iterations-per-loop 2"
        )
    };
}

/// The offline checks of the deployment files (`.ci/run` runs validate.sh before the tests).
const OFFLINE_CHECKS: &[&str] = &["deploy/validate.sh", "tests/tests/deploy_flags.rs"];

/// Every command of the docs, in the order they run. Commands that appear on several
/// pages (README.md and its detail page) are one entry.
static TABLE: &[Entry] = &[
    // ---- README.md: set-up ----------------------------------------------------------
    Entry {
        doc: "cargo run --release -p poms-master -- run --env striker2d --algo mape-iso --evals 20000 --out results/quickstart --overwrite",
        how: How::Run(&[wait(
            &[(
                "--evals 20000",
                "--evals 600 --initial-population 400 --batch-size 100",
            )],
            &[
                Stdout("done: 600 evaluations"),
                Stdout("results in results/quickstart"),
                File("results/quickstart/archive.csv"),
                File("results/quickstart/log.mcap"),
            ],
        )]),
    },
    Entry {
        doc: "cargo test --release --workspace",
        how: How::Covered {
            by: &[".ci/run"],
            why: "the test command itself: .ci/run runs exactly it, and this test runs inside it",
            check: Some(ci_runs_the_test_command),
        },
    },
    // ---- README.md: run an experiment; docs/formats.md: checkpoints ---------------------
    Entry {
        doc: "poms-master run --env bipedal-kicker --algo mape-iso --evals 100000 --seed 3 --out results/kicker-s3",
        // Killed at its loop-1 checkpoint (150 evaluations) with 250 still to go (a second
        // or more at Bipedal-Kicker's rate), for the `--resume` below.
        how: How::Run(&[wait(
            &[("--evals 100000", small!("400"))],
            &[
                Stdout("checkpoint: loop 1 done at 150 evaluations"),
                File("results/kicker-s3/checkpoint.pb"),
                // If this fails the run finished before the kill: raise its --evals.
                Missing("results/kicker-s3/archive.csv"),
            ],
        )
        .mode(Mode::KillAfter("checkpoint: loop 1 done"))]),
    },
    Entry {
        doc: "poms-master run --resume results/kicker-s3",
        how: How::Run(&[wait(
            &[],
            &[
                Stdout("resuming"),
                Stdout("done: 400 evaluations"),
                File("results/kicker-s3/archive.csv"),
                // Kept, for the larger budget below.
                File("results/kicker-s3/checkpoint.pb"),
            ],
        )]),
    },
    Entry {
        doc: "poms-master run --resume results/kicker-s3 --evals 500000",
        how: How::Run(&[wait(
            &[("--evals 500000", "--evals 500")],
            &[
                Stdout("budget 400 -> 500 evaluations, going on from the checkpoint at 350"),
                Stdout("done: 500 evaluations"),
                FileHas("results/kicker-s3/spec.toml", "evals = 500"),
                File("results/kicker-s3/archive.csv"),
            ],
        )]),
    },
    Entry {
        doc: "POMS_REFIT_CACHE=results/refits poms-master sweep --env bipedal-kicker --algos poms --seeds 1..3 --evals 200000 --out results/kicker200k",
        // One short run fills the cache; the same run into another folder takes its refit
        // from it and ends with the same archive. The fast schedule: a paper-schedule first
        // refit runs all 20,000 epochs, minutes on the kicker.
        how: How::Run(&[
            wait(
                &[(
                    "--seeds 1..3 --evals 200000",
                    concat!("--seeds 1..1 --ae-schedule fast ", small!("150")),
                )],
                &[
                    Stdout("sweep done: 1 run in results/kicker200k"),
                    Check(the_refit_cache_holds_a_refit),
                ],
            ),
            wait(
                &[
                    (
                        "--seeds 1..3 --evals 200000",
                        concat!("--seeds 1..1 --ae-schedule fast ", small!("150")),
                    ),
                    ("--out results/kicker200k", "--out results/kicker200k-again"),
                ],
                &[
                    Stdout("sweep done: 1 run in results/kicker200k-again"),
                    Check(the_run_made_again_has_the_same_archive),
                ],
            ),
        ]),
    },
    Entry {
        doc: "poms-master run --preset striker2d-poms",
        // The preset as it is (poms, the `paper` AE schedule), its budget shrunk by flags.
        how: How::Run(&[wait(
            &[("striker2d-poms", concat!("striker2d-poms ", small!("150")))],
            &[
                Stdout("done: 150 evaluations"),
                File("results/striker2d-poms-seed0/archive.csv"),
                FileHas("results/striker2d-poms-seed0/spec.toml", "algo = \"poms\""),
            ],
        )]),
    },
    // ---- README.md, docs/sweeps.md: a sweep and a report ------------------------------
    Entry {
        doc: "cargo run --release -p poms-master -- sweep --env striker2d --algos mape-iso,ps-uniform --seeds 1..5 --evals 20000 --out results/sweep",
        how: How::Run(&[wait(
            &[(
                "--seeds 1..5 --evals 20000",
                concat!("--seeds 1..2 ", small!("150")),
            )],
            &[
                Stdout("sweep done: 4 runs"),
                File("results/sweep/striker2d-mape-iso-seed1/archive.csv"),
                File("results/sweep/striker2d-ps-uniform-seed2/archive.csv"),
            ],
        )]),
    },
    Entry {
        doc: "cargo run --release -p poms-master -- sweep --env striker2d --algos mape-iso,ps-uniform --seeds 1..5 --evals 20000 --out results/sweep --status",
        // Seed 3 was never run by the entry above: two runs not started, and nothing run.
        how: How::Run(&[wait(
            &[(
                "--seeds 1..5 --evals 20000",
                concat!("--seeds 1..3 ", small!("150")),
            )],
            &[
                Stdout("[3/6] results/sweep/striker2d-mape-iso-seed3: not started"),
                Stdout(
                    "status: 6 runs in results/sweep: 4 complete, 0 running elsewhere, 0 to resume, carry on or re-run, 2 not started",
                ),
                Missing("results/sweep/striker2d-mape-iso-seed3"),
            ],
        )]),
    },
    Entry {
        doc: "cargo run --release -p poms-master -- report results/sweep --out results/report",
        how: How::Run(&[wait(
            &[],
            &[
                Stdout("report of 4 runs written to results/report"),
                FileHas("results/report/report.md", "ps-uniform"),
                Png("results/report/coverage-striker2d.png"),
                Png("results/report/heatmap-striker2d.png"),
            ],
        )]),
    },
    Entry {
        doc: "cargo run --release -p poms-master -- keep results/sweep/striker2d-mape-iso-seed1 --out kept/striker2d-mape-iso-seed1",
        how: How::Run(&[wait(
            &[],
            &[
                Stdout(
                    "kept results/sweep/striker2d-mape-iso-seed1 in kept/striker2d-mape-iso-seed1: spec.toml, coverage.csv, archive.csv, timing.csv",
                ),
                FileHas(
                    "kept/striker2d-mape-iso-seed1/timing.csv",
                    "striker2d,mape-iso,1,run,,,,",
                ),
                Missing("kept/striker2d-mape-iso-seed1/log.mcap"),
            ],
        )]),
    },
    // ---- README.md, docs/formats.md: replay and render --------------------------------
    Entry {
        doc: "poms-master replay results/X/log.mcap [--verify-cells K] [--cell C --render]",
        how: How::Run(&[
            wait(
                &[
                    ("results/X/", "results/quickstart/"),
                    (" [--verify-cells K] [--cell C --render]", ""),
                ],
                &[
                    Stdout("log complete: 600 evaluations"),
                    Stdout("verdict: replay reproduces the run"),
                ],
            ),
            wait(
                &[
                    ("results/X/", "results/quickstart/"),
                    ("[--verify-cells K] [--cell C --render]", "--verify-cells 3"),
                ],
                &[
                    Stdout("descriptor bit-identical -> ok"),
                    Stdout("verdict: replay reproduces the run"),
                ],
            ),
            wait(
                &[
                    ("results/X/", "results/quickstart/"),
                    (
                        "[--verify-cells K] [--cell C --render]",
                        "--cell {cell} --render",
                    ),
                ],
                &[
                    Stdout("verdict: replay reproduces the run"),
                    Png("results/quickstart/replay/render-cell-{cell}.png"),
                ],
            ),
        ]),
    },
    Entry {
        doc: "poms-master render --run results/quickstart --cell 7391",
        how: How::Run(&[wait(
            &[("--cell 7391", "--cell {cell}")],
            &[
                Stdout("wrote results/quickstart/render-cell-{cell}.png"),
                Png("results/quickstart/render-cell-{cell}.png"),
            ],
        )]),
    },
    Entry {
        doc: "poms-master render --run results/quickstart --cell 7391 --frames 6",
        how: How::Run(&[wait(
            &[("--cell 7391", "--cell {cell}")],
            &[
                Stdout("wrote results/quickstart/filmstrip-cell-{cell}.png"),
                Png("results/quickstart/filmstrip-cell-{cell}.png"),
            ],
        )]),
    },
    Entry {
        doc: "poms-master render --run results/quickstart --cell 7391 --scene elite.mcap",
        // What the file holds is checked message by message in
        // master/tests/foxglove_scene.rs; here, that the command writes one.
        how: How::Run(&[wait(
            &[("--cell 7391", "--cell {cell}")],
            &[
                Stdout("wrote elite.mcap (Foxglove scene"),
                Check(scene_is_a_foxglove_mcap),
            ],
        )]),
    },
    Entry {
        doc: "poms-master render --env bipedal-walker --params policy.f32 --out walker.png",
        // policy.f32: one Bipedal-Walker policy (2052 f32), which the reader brings.
        how: How::Run(
            &[wait(&[], &[Stdout("wrote walker.png"), Png("walker.png")])
                .prepare(write_walker_policy)],
        ),
    },
    // ---- docs/results.md: all eight algorithms ----------------------------------------
    Entry {
        doc: "ALL=mape-iso,mape-isolinedd,dde,poms,poms-no-jacobian,poms-pca,ps-uniform,ps-glorot",
        how: How::Run(&[wait(&[], &[Check(all_is_eight_algorithms)]).save(Save::Var("ALL"))]),
    },
    Entry {
        doc: "poms-master sweep --env striker2d --algos $ALL --seeds 1..3 --evals 50000 --threads 2 --out results/striker",
        // One seed of each of the eight, one loop each; the AE methods at the `paper`
        // schedule (sweep has no schedule flag), cheap at this size.
        how: How::Run(&[wait(
            &[(
                "--seeds 1..3 --evals 50000",
                concat!("--seeds 1..1 ", small!("150")),
            )],
            &[
                Stdout("sweep done: 8 runs in results/striker"),
                File("results/striker/striker2d-poms-seed1/archive.csv"),
                File("results/striker/striker2d-ps-glorot-seed1/archive.csv"),
            ],
        )]),
    },
    Entry {
        doc: "poms-master lineage results/X/log.mcap [--out lineage.md]",
        // On the PoMS run of the 2D-Striker sweep just above: its one loop has a row.
        how: How::Run(&[
            wait(
                &[
                    ("results/X/", "results/striker/striker2d-poms-seed1/"),
                    (" [--out lineage.md]", ""),
                ],
                &[
                    Stdout("# Lineage of parameter-space children: poms on striker2d"),
                    Stdout("| 1 | "),
                ],
            ),
            wait(
                &[
                    ("results/X/", "results/striker/striker2d-poms-seed1/"),
                    ("[--out lineage.md]", "--out lineage.md"),
                ],
                &[FileHas("lineage.md", "| parent parameter, this loop |")],
            ),
        ]),
    },
    Entry {
        doc: "poms-master sweep --env bipedal-kicker --algos $ALL --seeds 1..5 --evals 20000 --iterations-per-loop 20 --threads 2 --out results/kicker",
        // One seed of each of the eight, their initial population only: the loops of all
        // eight ran on 2D-Striker just above, and three more paper-schedule refits would
        // cost as much as the rest of this test.
        how: How::Run(&[wait(
            &[(
                "--seeds 1..5 --evals 20000 --iterations-per-loop 20",
                "--seeds 1..1 --evals 100 --initial-population 100",
            )],
            &[
                Stdout("sweep done: 8 runs in results/kicker"),
                File("results/kicker/bipedal-kicker-dde-seed1/archive.csv"),
                File("results/kicker/bipedal-kicker-mape-isolinedd-seed1/archive.csv"),
            ],
        )]),
    },
    Entry {
        doc: "poms-master run --env bipedal-kicker --algo poms --seed S --evals 20000 --iterations-per-loop 20 --ae-schedule fast [--mixing-errors at-insertion]",
        // Both variants; S = 1 and 2, so they do not share the default results folder.
        how: How::Run(&[
            wait(
                &[
                    ("--seed S", "--seed 1"),
                    ("--evals 20000 --iterations-per-loop 20", small!("150")),
                    (" [--mixing-errors at-insertion]", ""),
                ],
                &[
                    Stdout("done: 150 evaluations"),
                    FileHas(
                        "results/bipedal-kicker-poms-seed1/spec.toml",
                        "schedule = \"fast\"",
                    ),
                ],
            ),
            wait(
                &[
                    ("--seed S", "--seed 2"),
                    ("--evals 20000 --iterations-per-loop 20", small!("150")),
                    (
                        "[--mixing-errors at-insertion]",
                        "--mixing-errors at-insertion",
                    ),
                ],
                &[
                    Stdout("done: 150 evaluations"),
                    FileHas(
                        "results/bipedal-kicker-poms-seed2/spec.toml",
                        "mixing_errors = \"at-insertion\"",
                    ),
                ],
            ),
        ]),
    },
    Entry {
        // The repository's kept run data, copied into the test's folder, is reported there.
        doc: "poms-master report docs/results/runs/striker --out docs/results/striker",
        how: How::Run(&[wait(
            &[],
            &[
                Stdout("report of 24 runs written to docs/results/striker"),
                FileHas("docs/results/striker/report.md", "| poms † | 3 | 50000 |"),
                Png("docs/results/striker/coverage-striker2d.png"),
            ],
        )
        .prepare(|dir| copy_kept_runs(dir, "striker"))]),
    },
    Entry {
        // The repository's kept run data, copied into the test's folder, is reported there.
        doc: "poms-master report docs/results/runs/kicker --out docs/results/kicker",
        how: How::Run(&[wait(
            &[],
            &[
                Stdout("report of 40 runs written to docs/results/kicker"),
                FileHas("docs/results/kicker/report.md", "| poms † | 5 | 20000 |"),
                Png("docs/results/kicker/coverage-bipedal-kicker.png"),
            ],
        )
        .prepare(|dir| copy_kept_runs(dir, "kicker"))]),
    },
    Entry {
        // The repository's kept run data, copied into the test's folder, is reported there.
        doc: "poms-master report docs/results/runs/kicker200k --out docs/results/kicker200k --at 42000,82000,122000,162000,200000",
        how: How::Run(&[wait(
            &[],
            &[
                Stdout("written to docs/results/kicker200k"),
                FileHas(
                    "docs/results/kicker200k/report.md",
                    "| ps-uniform | 12.13 (11.73–12.30) | 16.27 (15.39–16.55) |",
                ),
                Png("docs/results/kicker200k/coverage-bipedal-kicker.png"),
            ],
        )
        .prepare(|dir| copy_kept_runs(dir, "kicker200k"))]),
    },
    Entry {
        // The repository's kept run data, copied into the test's folder, is reported there.
        doc: "poms-master report docs/results/runs/kicker500k --out docs/results/kicker500k --at 100000,200000,300000,400000,500000",
        how: How::Run(&[wait(
            &[],
            &[
                Stdout("written to docs/results/kicker500k"),
                FileHas(
                    "docs/results/kicker500k/report.md",
                    "| mape-iso | 3 | 500000 | 30.07 |",
                ),
                Png("docs/results/kicker500k/coverage-bipedal-kicker.png"),
            ],
        )
        .prepare(|dir| copy_kept_runs(dir, "kicker500k"))]),
    },
    Entry {
        doc: "poms-master sweep --env bipedal-kicker --algos poms-no-jacobian --latent-spread std --seeds 1..5 --evals 20000 --iterations-per-loop 20 --threads 1 --out results/kicker-std",
        // One seed, two short loops: the flag reaches the spec and the run is the variant.
        how: How::Run(&[wait(
            &[(
                "--seeds 1..5 --evals 20000 --iterations-per-loop 20",
                concat!("--seeds 1..1 ", small!("150")),
            )],
            &[
                Stdout("sweep done: 1 run in results/kicker-std"),
                FileHas(
                    "results/kicker-std/bipedal-kicker-poms-no-jacobian-seed1/spec.toml",
                    "latent_spread = \"std\"",
                ),
            ],
        )]),
    },
    Entry {
        // The repository's kept run data, copied into the test's folder, is reported there.
        doc: "poms-master report docs/results/runs/kicker-std docs/results/runs/kicker/bipedal-kicker-mape-iso-seed* docs/results/runs/kicker/bipedal-kicker-poms-no-jacobian-seed* docs/results/runs/kicker/bipedal-kicker-ps-uniform-seed* --out docs/results/kicker-std --at 6000,10000,14000",
        how: How::Run(&[wait(
            &[],
            &[
                Stdout("report of 20 runs written to docs/results/kicker-std"),
                FileHas(
                    "docs/results/kicker-std/report.md",
                    "| poms-no-jacobian [std] † | 5 | 20000 | 10.34 |",
                ),
                Png("docs/results/kicker-std/coverage-bipedal-kicker.png"),
            ],
        )
        .prepare(|dir| {
            copy_kept_runs(dir, "kicker-std");
            copy_kept_runs(dir, "kicker");
        })]),
    },
    Entry {
        doc: "poms-master sweep --env bipedal-kicker --algos mape-iso --sigma S --seeds 1..5 --evals 20000 --iterations-per-loop 20 --threads 1 --out results/kicker-sigma/S",
        // One seed, two short loops, S = 0.01: the width reaches the spec.
        how: How::Run(&[wait(
            &[
                ("--sigma S", "--sigma 0.01"),
                (
                    "--seeds 1..5 --evals 20000 --iterations-per-loop 20",
                    concat!("--seeds 1..1 ", small!("150")),
                ),
                ("results/kicker-sigma/S", "results/kicker-sigma/0.01"),
            ],
            &[
                Stdout("sweep done: 1 run in results/kicker-sigma/0.01"),
                FileHas(
                    "results/kicker-sigma/0.01/bipedal-kicker-mape-iso-seed1/spec.toml",
                    "sigma = 0.01",
                ),
            ],
        )]),
    },
    Entry {
        // The repository's kept run data, copied into the test's folder, is reported there.
        doc: "poms-master report docs/results/runs/kicker-sigma docs/results/runs/kicker/bipedal-kicker-mape-iso-seed* docs/results/runs/kicker/bipedal-kicker-poms-seed* docs/results/runs/kicker/bipedal-kicker-poms-pca-seed* docs/results/runs/kicker/bipedal-kicker-dde-seed* --out docs/results/kicker-sigma --at 6000,10000,14000",
        how: How::Run(&[wait(
            &[],
            &[
                Stdout("written to docs/results/kicker-sigma"),
                FileHas(
                    "docs/results/kicker-sigma/report.md",
                    "| mape-iso [σ 0.01] | 5 | 20000 | 19.33 |",
                ),
                Png("docs/results/kicker-sigma/coverage-bipedal-kicker.png"),
            ],
        )
        .prepare(|dir| {
            copy_kept_runs(dir, "kicker-sigma");
            copy_kept_runs(dir, "kicker");
        })]),
    },
    // ---- README.md, docs/deployment.md: the token -------------------------------------
    Entry {
        doc: "cp deploy/poms.env.example deploy/poms.env",
        // deploy/poms.env.example: the committed one, copied into the folder.
        how: How::Run(&[
            wait(&[], &[FileHas("deploy/poms.env", "POMS_TOKEN=")]).prepare(copy_env_example)
        ]),
    },
    Entry {
        doc: "sed -i \"s/^POMS_TOKEN=.*/POMS_TOKEN=$(openssl rand -hex 32)/\" deploy/poms.env",
        how: How::Run(&[wait(&[], &[Check(env_file_has_a_real_token)])]),
    },
    Entry {
        doc: "export POMS_TOKEN=$(sed -n 's/^POMS_TOKEN=//p' deploy/poms.env)",
        how: How::Run(&[wait(&[], &[Check(token_is_the_env_files)]).save(Save::Var("POMS_TOKEN"))]),
    },
    // ---- README.md, docs/deployment.md: serve, workers, clients ------------------------
    Entry {
        doc: "poms-master serve --listen 0.0.0.0:50051 --results results --token \"$POMS_TOKEN\"",
        // On 127.0.0.1 and a free port; `results` is the folder the runs above wrote to.
        how: How::Run(&[wait(
            &[("0.0.0.0:50051", "127.0.0.1:0")],
            &[Stdout("listening on 127.0.0.1:")],
        )
        .mode(Mode::Background("listening on"))
        .save(Save::Addr)]),
    },
    Entry {
        doc: "poms-worker --master http://MASTER:50051 --token \"$POMS_TOKEN\"",
        how: How::Run(&[wait(
            &[("MASTER:50051", "{addr}")],
            &[Stdout("connected to http://{addr}")],
        )
        .mode(Mode::Background("connected to"))]),
    },
    Entry {
        doc: "poms-master submit --master http://MASTER:50051 --token \"$POMS_TOKEN\" --env striker2d --algo mape-iso --evals 200000 --watch",
        how: How::Run(&[wait(
            &[
                ("MASTER:50051", "{addr}"),
                ("--evals 200000", small!("150")),
            ],
            &[
                Stdout("{id} done striker2d mape-iso · 150/150 evals"),
                File("results/{id}/archive.csv"),
            ],
        )
        .save(Save::Id)]),
    },
    Entry {
        doc: "poms-master list|status ID|watch ID|cancel ID --master http://MASTER:50051 --token \"$POMS_TOKEN\"",
        // The finished experiment of `submit --watch`; cancelling it changes nothing.
        how: How::Run(&[
            wait(
                &[
                    ("list|status ID|watch ID|cancel ID", "list"),
                    ("MASTER:50051", "{addr}"),
                ],
                &[Stdout("{id} done")],
            ),
            wait(
                &[
                    ("list|status ID|watch ID|cancel ID", "status {id}"),
                    ("MASTER:50051", "{addr}"),
                ],
                &[Stdout("{id} done striker2d mape-iso")],
            ),
            wait(
                &[
                    ("list|status ID|watch ID|cancel ID", "watch {id}"),
                    ("MASTER:50051", "{addr}"),
                ],
                &[Stdout("{id} done striker2d mape-iso")],
            ),
            // stderr too: it says the cancel did nothing.
            wait(
                &[
                    ("list|status ID|watch ID|cancel ID", "cancel {id}"),
                    ("MASTER:50051", "{addr}"),
                    ("\"$POMS_TOKEN\"", "\"$POMS_TOKEN\" 2>&1"),
                ],
                &[
                    Stdout("{id} done striker2d mape-iso"),
                    Stdout("{id} had already ended: nothing to cancel"),
                ],
            ),
        ]),
    },
    Entry {
        doc: "cargo run --release -p poms-master -- sweep --master http://MASTER:50051 --env striker2d --algos mape-iso,ps-uniform --seeds 1..5 --evals 20000",
        // The token comes from POMS_TOKEN, exported above.
        how: How::Run(&[wait(
            &[
                ("MASTER:50051", "{addr}"),
                (
                    "--seeds 1..5 --evals 20000",
                    concat!("--seeds 1..2 ", small!("150")),
                ),
            ],
            &[Stdout("sweep done on http://{addr}: 4 runs (4 submitted")],
        )]),
    },
    // ---- docs/deployment.md: docker-compose --------------------------------------------
    Entry {
        doc: "bash deploy/e2e.sh",
        how: How::Covered {
            by: &["deploy/e2e.sh", "deploy/validate.sh"],
            why: "needs a Docker engine and root, and a cold image build alone takes ~22 min on \
                  2 cores, so it is run by hand (docs/deployment.md has what it printed); \
                  validate.sh checks the files it uses offline in CI",
            check: Some(compose_has_master_and_worker),
        },
    },
    Entry {
        doc: "docker compose build",
        how: How::Covered {
            by: OFFLINE_CHECKS,
            why: "no container engine here: validate.sh runs `docker compose config` on the compose \
                  file and checks the Dockerfile's dependency layer (cargo metadata --locked); \
                  deploy_flags checks the Dockerfile copies every member and ships both binaries",
            check: Some(compose_has_master_and_worker),
        },
    },
    Entry {
        doc: "docker compose up -d --scale worker=4",
        how: How::Covered {
            by: &["deploy/validate.sh", "tests/tests/compose_topology.rs"],
            why: "no container engine here: validate.sh checks the compose file; compose_topology \
                  starts the services' own commands and env file as processes (a master, 3 workers, \
                  an experiment to its end)",
            check: Some(compose_has_master_and_worker),
        },
    },
    Entry {
        doc: "docker compose up -d --scale worker=8",
        how: How::Covered {
            by: &[
                "deploy/validate.sh",
                "tests/tests/compose_topology.rs",
                "tests/tests/late_workers.rs",
            ],
            why: "as `up --scale worker=4`; workers joining mid-experiment: late_workers",
            check: Some(compose_has_master_and_worker),
        },
    },
    Entry {
        doc: "docker compose run --rm master poms-master submit --master http://master:50051 --env bipedal-walker --algo ps-glorot --evals 200000 --seed 1 --watch",
        // The command inside the container, run here against the test's master (the
        // container part: compose_topology, validate.sh).
        how: How::Run(&[wait(
            &[
                ("docker compose run --rm master ", ""),
                ("http://master:50051", "http://{addr}"),
                ("--evals 200000", small!("150")),
            ],
            &[
                Stdout(" done bipedal-walker ps-glorot · 150/150 evals"),
                Check(compose_service_master),
            ],
        )]),
    },
    Entry {
        doc: "docker compose run --rm master poms-master list --master http://master:50051",
        how: How::Run(&[wait(
            &[
                ("docker compose run --rm master ", ""),
                ("http://master:50051", "http://{addr}"),
            ],
            &[Stdout("{id} done"), Check(compose_service_master)],
        )]),
    },
    Entry {
        doc: "cargo run --release -p poms-master -- submit --master http://127.0.0.1:50051 --env striker2d --evals 20000",
        // The published port is the test master's; no --watch: prints the id and returns.
        how: How::Run(&[wait(
            &[
                ("127.0.0.1:50051", "{addr}"),
                ("--evals 20000", small!("150")),
            ],
            &[Stdout("striker2d-mape-iso-seed0-")],
        )]),
    },
    // ---- docs/deployment.md: Kubernetes ------------------------------------------------
    Entry {
        doc: "kubectl create secret generic poms-token --from-env-file=deploy/poms.env",
        how: How::Covered {
            by: OFFLINE_CHECKS,
            why: "no cluster here: deploy_flags checks every secretRef of the manifests has its \
                  example Secret with the env file's keys; the env file is made and read above",
            check: Some(k8s_secret_poms_token),
        },
    },
    Entry {
        doc: "kubectl apply -k deploy/k8s",
        how: How::Covered {
            by: OFFLINE_CHECKS,
            why: "no cluster here: validate.sh validates every manifest (kubernetes-validate \
                  --strict, 1.27 and 1.37) and the kustomize rendering; deploy_flags checks the \
                  kustomization lists every manifest and every flag exists in --help",
            check: Some(k8s_kustomization),
        },
    },
    Entry {
        doc: "kubectl scale deployment/poms-worker --replicas=10",
        how: How::Covered {
            by: OFFLINE_CHECKS,
            why: "no cluster here: the worker Deployment is validated with the other manifests",
            check: Some(k8s_worker_deployment),
        },
    },
    Entry {
        doc: "kubectl port-forward service/poms-master 50051:50051 &",
        how: How::Covered {
            by: OFFLINE_CHECKS,
            why: "no cluster here: deploy_flags checks the Service port is the master's listen port",
            check: Some(k8s_master_service_port),
        },
    },
    Entry {
        doc: "cargo run --release -p poms-master -- submit --master http://127.0.0.1:50051 --env panda-striker --evals 100000 --watch",
        // Through the port-forward: the test master's address.
        how: How::Run(&[wait(
            &[
                ("127.0.0.1:50051", "{addr}"),
                ("--evals 100000", small!("150")),
            ],
            &[Stdout(" done panda-striker mape-iso · 150/150 evals")],
        )]),
    },
    Entry {
        doc: "kubectl exec deploy/poms-master -- poms-master list --master http://127.0.0.1:50051",
        // The command inside the master's pod, run here against the test's master.
        how: How::Run(&[wait(
            &[
                ("kubectl exec deploy/poms-master -- ", ""),
                ("127.0.0.1:50051", "{addr}"),
            ],
            &[Stdout("{id} done"), Check(k8s_master_deployment)],
        )]),
    },
];

/// General rewrites of a command's start (after the entry's own edits).
const PREFIXES: &[(&str, &str)] = &[("cargo run --release -p poms-master -- ", "poms-master ")];

// -------------------------------------------------------------------------------------
// Reading the docs

/// Fence languages whose blocks are shell commands.
const SHELL_FENCES: [&str; 5] = ["sh", "bash", "shell", "console", "zsh"];

/// One command of a docs page.
#[derive(Debug, Clone, PartialEq)]
struct DocCommand {
    page: String,
    line: usize,
    text: String,
}

/// The commands of the shell blocks of one Markdown page.
fn extract(page: &str, markdown: &str) -> Vec<DocCommand> {
    let mut commands = Vec::new();
    let mut block: Option<bool> = None; // Some(is a shell block) inside a fence
    let mut pending: Option<(usize, String)> = None;
    for (index, raw) in markdown.lines().enumerate() {
        let trimmed = raw.trim();
        if let Some(info) = trimmed.strip_prefix("```") {
            if block.is_some() {
                block = None;
                if let Some((line, text)) = pending.take() {
                    push_command(&mut commands, page, line, &text);
                }
            } else {
                let lang = info
                    .trim()
                    .split(|c: char| c.is_whitespace() || c == ',' || c == '{')
                    .next()
                    .unwrap_or_default();
                block = Some(SHELL_FENCES.contains(&lang));
            }
            continue;
        }
        if block != Some(true) {
            continue;
        }
        let (line, mut text) = match pending.take() {
            Some((line, text)) => (line, format!("{text} {trimmed}")),
            None => (index + 1, trimmed.to_owned()),
        };
        if text.ends_with('\\') && !text.ends_with("\\\\") {
            text.pop();
            pending = Some((line, text));
            continue;
        }
        push_command(&mut commands, page, line, &text);
    }
    if let Some((line, text)) = pending {
        push_command(&mut commands, page, line, &text);
    }
    commands
}

fn push_command(commands: &mut Vec<DocCommand>, page: &str, line: usize, text: &str) {
    let text = normalize(text);
    if !text.is_empty() {
        commands.push(DocCommand {
            page: page.to_owned(),
            line,
            text,
        });
    }
}

/// Cuts a shell comment (a `#` starting a word outside quotes) and makes each run of
/// blanks outside quotes one space.
fn normalize(line: &str) -> String {
    let mut out = String::new();
    let mut quote: Option<char> = None;
    let mut escaped = false;
    let mut blank = false;
    for c in line.chars() {
        if quote.is_none() && !escaped {
            if c.is_whitespace() {
                blank = true;
                continue;
            }
            if c == '#' && (blank || out.is_empty()) {
                break;
            }
        }
        if blank && !out.is_empty() {
            out.push(' ');
        }
        blank = false;
        out.push(c);
        if escaped {
            escaped = false;
        } else if c == '\\' && quote != Some('\'') {
            escaped = true;
        } else if quote == Some(c) {
            quote = None;
        } else if quote.is_none() && (c == '"' || c == '\'') {
            quote = Some(c);
        }
    }
    out
}

/// The commands of README.md and docs/*.md.
fn docs_commands(root: &Path) -> Vec<DocCommand> {
    docs_pages(root)
        .iter()
        .flat_map(|page| {
            let text = std::fs::read_to_string(root.join(page))
                .unwrap_or_else(|e| panic!("{}: {e}", page.display()));
            extract(&page.to_string_lossy(), &text)
        })
        .collect()
}

/// What is wrong between the docs' commands and the table: a command neither run nor
/// listed, an entry no page has, an entry twice, a covering file that does not exist.
fn listing_problems(commands: &[DocCommand], table: &[Entry], root: &Path) -> Vec<String> {
    let mut problems = Vec::new();
    let known: BTreeSet<&str> = table.iter().map(|e| e.doc).collect();
    for command in commands {
        if !known.contains(command.text.as_str()) {
            problems.push(format!(
                "{}:{}: `{}` is neither run nor listed: add it to the table in \
                 tests/tests/doc_commands.rs (run it with a small budget, or name the test or \
                 script that covers it and why)",
                command.page, command.line, command.text
            ));
        }
    }
    let in_docs: BTreeSet<&str> = commands.iter().map(|c| c.text.as_str()).collect();
    let mut seen = BTreeSet::new();
    for entry in table {
        if !seen.insert(entry.doc) {
            problems.push(format!(
                "`{}` is in the table of tests/tests/doc_commands.rs twice",
                entry.doc
            ));
        }
        if !in_docs.contains(entry.doc) {
            problems.push(format!(
                "`{}` is in the table of tests/tests/doc_commands.rs but on no docs page any \
                 more: update or remove its entry",
                entry.doc
            ));
        }
        if let How::Covered { by, why, check } = &entry.how {
            if by.is_empty() || why.is_empty() {
                problems.push(format!(
                    "`{}`: a covered entry names what covers it and why",
                    entry.doc
                ));
            }
            for path in *by {
                if !root.join(path).is_file() {
                    problems.push(format!(
                        "`{}`: covered by {path}, which does not exist",
                        entry.doc
                    ));
                }
            }
            if let Some(check) = check
                && let Err(e) = check(root)
            {
                problems.push(format!("`{}`: {e}", entry.doc));
            }
        }
    }
    problems
}

// -------------------------------------------------------------------------------------
// Running

/// The reader's session: the folder, the shell variables set so far, what earlier
/// commands printed, the servers and workers still running.
struct Ctx {
    dir: PathBuf,
    bin: PathBuf,
    vars: BTreeMap<String, String>,
    addr: Option<String>,
    id: Option<String>,
    running: Vec<Running>,
    /// Commands started so far that do not run to their end (their stderr logs).
    started: usize,
}

impl Ctx {
    fn new(dir: PathBuf) -> Self {
        let master = binary("poms-master");
        binary("poms-worker");
        Self {
            dir,
            bin: master.parent().expect("the binaries' folder").to_owned(),
            vars: BTreeMap::new(),
            addr: None,
            id: None,
            running: Vec::new(),
            started: 0,
        }
    }

    /// Fills in `{addr}`, `{id}` and `{cell}`.
    fn fill(&self, text: &str) -> Result<String, String> {
        let mut text = text.to_owned();
        if text.contains("{addr}") {
            let addr = self.addr.as_deref().ok_or("`{addr}` before a serve ran")?;
            text = text.replace("{addr}", addr);
        }
        if text.contains("{id}") {
            let id = self
                .id
                .as_deref()
                .ok_or("`{id}` before a submit printed one")?;
            text = text.replace("{id}", id);
        }
        if text.contains("{cell}") {
            text = text.replace("{cell}", &self.cell()?);
        }
        Ok(text)
    }

    /// A filled cell of results/quickstart: its archive's last row (cell 0, the
    /// untouched puck, comes first).
    fn cell(&self) -> Result<String, String> {
        let path = self.dir.join("results/quickstart/archive.csv");
        let archive =
            std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        archive
            .lines()
            .skip(1)
            .last()
            .and_then(|row| row.split(',').next())
            .map(str::to_owned)
            .ok_or_else(|| format!("{} holds no elite", path.display()))
    }

    /// `sh -c SCRIPT` in the folder: the binaries first on PATH, the shell variables of
    /// the session, none of the caller's POMS_* settings.
    fn shell(&self, script: &str) -> Command {
        let mut command = Command::new("sh");
        command.arg("-c").arg(script).current_dir(&self.dir);
        for (name, _) in std::env::vars_os() {
            if name.to_string_lossy().starts_with("POMS_") {
                command.env_remove(&name);
            }
        }
        let path = std::env::var_os("PATH").unwrap_or_default();
        let paths = std::iter::once(self.bin.clone()).chain(std::env::split_paths(&path));
        command.env("PATH", std::env::join_paths(paths).expect("PATH entries"));
        command.envs(&self.vars);
        command.stdin(Stdio::null());
        command
    }
}

/// A command left running; killed when dropped.
struct Running {
    child: Child,
    lines: Receiver<String>,
    seen: Vec<String>,
    log: PathBuf,
}

impl Running {
    fn start(mut command: Command, log: PathBuf) -> Result<Self, String> {
        let stderr = std::fs::File::create(&log).map_err(|e| format!("{}: {e}", log.display()))?;
        let mut child = command
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .map_err(|e| format!("sh does not start: {e}"))?;
        let stdout = child.stdout.take().ok_or("no stdout pipe")?;
        let (tx, lines) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Ok(Self {
            child,
            lines,
            seen: Vec::new(),
            log,
        })
    }

    /// Waits (at most [`WAIT`]) for a stdout line holding `needle`.
    fn wait_for_line(&mut self, needle: &str) -> Result<String, String> {
        let deadline = Instant::now() + WAIT;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    self.seen.push(line.clone());
                    if line.contains(needle) {
                        return Ok(line);
                    }
                }
                Err(RecvTimeoutError::Timeout) => {
                    return Err(format!("no line with `{needle}` within {WAIT:?}"));
                }
                Err(RecvTimeoutError::Disconnected) => {
                    let status = self.child.wait().map(|s| s.to_string()).unwrap_or_default();
                    return Err(format!("exited ({status}) before printing `{needle}`"));
                }
            }
        }
    }

    fn stderr(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Runs `command` to its end, at most [`WAIT`].
fn run_to_end(mut command: Command) -> Result<Output, String> {
    let child = command
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| format!("sh does not start: {e}"))?;
    let pid = child.id();
    let (tx, rx) = channel();
    std::thread::spawn(move || {
        let _ = tx.send(child.wait_with_output());
    });
    match rx.recv_timeout(WAIT) {
        Ok(output) => output.map_err(|e| format!("waiting for it: {e}")),
        Err(_) => {
            let _ = Command::new("kill")
                .args(["-KILL", &pid.to_string()])
                .status();
            Err(format!("did not finish within {WAIT:?}"))
        }
    }
}

/// The docs line with the step's edits and the general prefixes applied.
fn rewrite(doc: &str, edits: &[(&str, &str)]) -> Result<String, String> {
    let mut line = doc.to_owned();
    for (from, to) in edits {
        if !line.contains(from) {
            return Err(format!(
                "the edit `{from}` → `{to}` does not match `{line}`: the docs changed, update \
                 the table in tests/tests/doc_commands.rs"
            ));
        }
        line = line.replace(from, to);
    }
    for (prefix, binary) in PREFIXES {
        if let Some(rest) = line.strip_prefix(prefix) {
            line = format!("{binary}{rest}");
        }
    }
    if line.starts_with("cargo ") {
        return Err(format!("`{line}` would run cargo from inside the tests"));
    }
    Ok(line)
}

/// Whether `line` starts with an environment assignment (`NAME=value ...`).
fn starts_with_assignment(line: &str) -> bool {
    let first = line.split_whitespace().next().unwrap_or_default();
    first.split_once('=').is_some_and(|(name, _)| {
        !name.is_empty() && name.chars().all(|c| c == '_' || c.is_ascii_alphanumeric())
    })
}

fn tail(text: &str) -> &str {
    const KEEP: usize = 3000;
    let mut start = text.len().saturating_sub(KEEP);
    while !text.is_char_boundary(start) {
        start += 1;
    }
    &text[start..]
}

/// Runs one step of a docs command; the error says what failed and shows the output.
fn run_step(ctx: &mut Ctx, doc: &str, step: &Step) -> Result<(), String> {
    let line = ctx.fill(&rewrite(doc, step.edits)?)?;
    let dir = ctx.dir.clone();
    if let Some(prepare) = step.prepare {
        prepare(&ctx.dir);
    }
    let script = match step.save {
        Save::Var(name) => format!("{line}\nprintf '%s' \"${name}\""),
        // `exec NAME=value cmd` is not sh: an assignment in front goes through env(1).
        _ if starts_with_assignment(&line) => format!("exec env {line}"),
        _ => format!("exec {line}"),
    };
    let context = |status: &str, stdout: &str, stderr: &str| {
        format!(
            "`{doc}`\n  ran: sh -c '{script}' in {}\n  {status}\n  stdout (end):\n{}\n  stderr (end):\n{}",
            dir.display(),
            tail(stdout),
            tail(stderr)
        )
    };
    let stdout = match step.mode {
        Mode::Wait => {
            let output = run_to_end(ctx.shell(&script)).map_err(|e| context(&e, "", ""))?;
            let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
            let stderr = String::from_utf8_lossy(&output.stderr);
            if !output.status.success() {
                return Err(context(
                    &format!("failed: {}", output.status),
                    &stdout,
                    &stderr,
                ));
            }
            stdout
        }
        Mode::Background(ready) | Mode::KillAfter(ready) => {
            ctx.started += 1;
            let log = ctx.dir.join(format!("started-{}.log", ctx.started));
            let mut running = Running::start(ctx.shell(&script), log)?;
            let ready_line = match running.wait_for_line(ready) {
                Ok(line) => line,
                Err(e) => return Err(context(&e, &running.seen.join("\n"), &running.stderr())),
            };
            if let Save::Addr = step.save {
                let addr = ready_line.rsplit(' ').next().unwrap_or_default().to_owned();
                ctx.addr = Some(addr);
            }
            let stdout = running.seen.join("\n");
            if let Mode::KillAfter(_) = step.mode {
                drop(running); // SIGKILL
            } else {
                ctx.running.push(running);
            }
            stdout
        }
    };
    match step.save {
        Save::Id => {
            let id = stdout.lines().next().unwrap_or_default().trim().to_owned();
            if id.is_empty() || id.contains(' ') {
                return Err(context("printed no experiment id first", &stdout, ""));
            }
            ctx.id = Some(id);
        }
        Save::Var(name) => {
            ctx.vars.insert(name.to_owned(), stdout.clone());
        }
        Save::Nothing | Save::Addr => {}
    }
    for expect in step.expect {
        check(ctx, expect, &stdout).map_err(|e| context(&format!("ran, but {e}"), &stdout, ""))?;
    }
    Ok(())
}

fn check(ctx: &Ctx, expect: &Expect, stdout: &str) -> Result<(), String> {
    let path = |p: &str| ctx.fill(p).map(|p| ctx.dir.join(p));
    match *expect {
        Stdout(text) => {
            let text = ctx.fill(text)?;
            if !stdout.contains(&text) {
                return Err(format!("its output has no `{text}`"));
            }
        }
        File(p) => {
            let path = path(p)?;
            let len = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
            if !path.is_file() || len == 0 {
                return Err(format!("no file {} (or an empty one)", path.display()));
            }
        }
        FileHas(p, text) => {
            let path = path(p)?;
            let content =
                std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
            if !content.contains(text) {
                return Err(format!("{} has no `{text}`", path.display()));
            }
        }
        Png(p) => {
            let path = path(p)?;
            let bytes = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
            if !bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
                return Err(format!("{} is not a PNG", path.display()));
            }
        }
        Missing(p) => {
            let path = path(p)?;
            if path.exists() {
                return Err(format!("{} exists", path.display()));
            }
        }
        Check(f) => f(ctx, stdout)?,
    }
    Ok(())
}

// -------------------------------------------------------------------------------------
// What the reader brings, and the checks of single entries

/// `elite.mcap` is an MCAP file registering Foxglove's scene schema.
fn scene_is_a_foxglove_mcap(ctx: &Ctx, _: &str) -> Result<(), String> {
    let path = ctx.dir.join("elite.mcap");
    let bytes = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    if !bytes.starts_with(b"\x89MCAP0\r\n") {
        return Err(format!("{} is not an MCAP file", path.display()));
    }
    let name = b"foxglove.SceneUpdate";
    if !bytes.windows(name.len()).any(|w| w == name) {
        return Err(format!(
            "{} registers no foxglove.SceneUpdate schema",
            path.display()
        ));
    }
    Ok(())
}

/// One Bipedal-Walker policy (2052 parameters, README's table) of values in [-1, 1).
fn write_walker_policy(dir: &Path) {
    let bytes: Vec<u8> = (0..2052u32)
        .flat_map(|i| ((((i * 37) % 200) as f32 - 100.0) / 100.0).to_le_bytes())
        .collect();
    std::fs::write(dir.join("policy.f32"), bytes).expect("write policy.f32");
}

fn copy_env_example(dir: &Path) {
    std::fs::create_dir_all(dir.join("deploy")).expect("deploy/ in the test folder");
    std::fs::copy(
        workspace_root().join("deploy/poms.env.example"),
        dir.join("deploy/poms.env.example"),
    )
    .expect("copy deploy/poms.env.example");
}

/// Copies the repository's `docs/results/runs/SET/` (spec, coverage, archive and timing of
/// each run) into the test's folder, so a report command from the docs runs on the kept
/// data without writing into the repository.
fn copy_kept_runs(dir: &Path, set: &str) {
    copy_tree(
        &workspace_root().join("docs/results/runs").join(set),
        &dir.join("docs/results/runs").join(set),
    );
}

/// Copies a folder and everything under it (a set's runs, or its variants' folders of runs).
fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("a folder in the test folder");
    for entry in std::fs::read_dir(from).expect("a kept folder") {
        let path = entry.expect("a kept entry").path();
        let into = to.join(path.file_name().expect("a name"));
        if path.is_dir() {
            copy_tree(&path, &into);
        } else {
            std::fs::copy(&path, &into).expect("copy a kept run file");
        }
    }
}

fn the_refit_cache_holds_a_refit(ctx: &Ctx, _: &str) -> Result<(), String> {
    let cache = ctx.dir.join("results/refits");
    let names: Vec<String> = std::fs::read_dir(&cache)
        .map_err(|e| format!("{}: {e}", cache.display()))?
        .filter_map(Result::ok)
        .map(|entry| entry.file_name().to_string_lossy().into_owned())
        .collect();
    if names.len() != 1 || !names[0].starts_with("refit-") {
        return Err(format!(
            "{} holds {names:?}, not one refit",
            cache.display()
        ));
    }
    Ok(())
}

fn the_run_made_again_has_the_same_archive(ctx: &Ctx, _: &str) -> Result<(), String> {
    let read = |sweep: &str| {
        let path = ctx.dir.join(format!(
            "results/{sweep}/bipedal-kicker-poms-seed1/archive.csv"
        ));
        std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))
    };
    if read("kicker200k")? != read("kicker200k-again")? {
        return Err("the run made again with the refit cache has another archive".into());
    }
    Ok(())
}

fn all_is_eight_algorithms(ctx: &Ctx, _: &str) -> Result<(), String> {
    let all = ctx.vars.get("ALL").map(String::as_str).unwrap_or_default();
    if all.split(',').count() != 8 {
        return Err(format!("ALL is `{all}`, not the eight algorithms"));
    }
    Ok(())
}

fn env_file_token(dir: &Path) -> Result<String, String> {
    let path = dir.join("deploy/poms.env");
    let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    text.lines()
        .find_map(|l| l.strip_prefix("POMS_TOKEN="))
        .map(str::to_owned)
        .ok_or_else(|| format!("{} has no POMS_TOKEN= line", path.display()))
}

fn env_file_has_a_real_token(ctx: &Ctx, _: &str) -> Result<(), String> {
    let token = env_file_token(&ctx.dir)?;
    if token.len() != 64 || !token.chars().all(|c| c.is_ascii_hexdigit()) {
        return Err(format!(
            "the token in deploy/poms.env is `{token}`, not 64 hex digits"
        ));
    }
    Ok(())
}

fn token_is_the_env_files(ctx: &Ctx, _: &str) -> Result<(), String> {
    let token = env_file_token(&ctx.dir)?;
    match ctx.vars.get("POMS_TOKEN") {
        Some(value) if *value == token => Ok(()),
        other => Err(format!(
            "POMS_TOKEN is {other:?}, not the env file's `{token}`"
        )),
    }
}

fn ci_runs_the_test_command(root: &Path) -> Result<(), String> {
    let ci = std::fs::read_to_string(root.join(".ci/run")).map_err(|e| format!(".ci/run: {e}"))?;
    if !ci
        .lines()
        .any(|l| l.trim() == "cargo test --release --workspace")
    {
        return Err(".ci/run does not run `cargo test --release --workspace`".into());
    }
    Ok(())
}

fn yaml_documents(path: &Path) -> Result<Vec<serde_norway::Value>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut documents = Vec::new();
    for document in serde_norway::Deserializer::from_str(&text) {
        let value = serde_norway::Value::deserialize(document)
            .map_err(|e| format!("{}: {e}", path.display()))?;
        if !value.is_null() {
            documents.push(value);
        }
    }
    Ok(documents)
}

fn compose_has_master_and_worker(root: &Path) -> Result<(), String> {
    let compose = yaml_documents(&root.join("docker-compose.yml"))?;
    for service in ["master", "worker"] {
        if compose.iter().all(|d| d["services"][service].is_null()) {
            return Err(format!("docker-compose.yml has no service `{service}`"));
        }
    }
    Ok(())
}

fn compose_service_master(_: &Ctx, _: &str) -> Result<(), String> {
    compose_has_master_and_worker(&workspace_root())
}

/// The manifest objects of `kind` named `name` under deploy/k8s/.
fn k8s_objects(root: &Path, kind: &str, name: &str) -> Result<Vec<serde_norway::Value>, String> {
    let dir = root.join("deploy/k8s");
    let mut found = Vec::new();
    let entries = std::fs::read_dir(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    for entry in entries {
        let path = entry.map_err(|e| e.to_string())?.path();
        if path.extension().is_some_and(|e| e == "yaml") {
            found.extend(yaml_documents(&path)?.into_iter().filter(|d| {
                d["kind"].as_str() == Some(kind) && d["metadata"]["name"].as_str() == Some(name)
            }));
        }
    }
    if found.is_empty() {
        return Err(format!("deploy/k8s/ has no {kind} `{name}`"));
    }
    Ok(found)
}

fn k8s_secret_poms_token(root: &Path) -> Result<(), String> {
    k8s_objects(root, "Secret", "poms-token")?;
    let example = std::fs::read_to_string(root.join("deploy/poms.env.example"))
        .map_err(|e| format!("deploy/poms.env.example: {e}"))?;
    if !example.lines().any(|l| l.starts_with("POMS_TOKEN=")) {
        return Err("deploy/poms.env.example sets no POMS_TOKEN".into());
    }
    Ok(())
}

fn k8s_kustomization(root: &Path) -> Result<(), String> {
    if !root.join("deploy/k8s/kustomization.yaml").is_file() {
        return Err("deploy/k8s has no kustomization.yaml".into());
    }
    Ok(())
}

fn k8s_worker_deployment(root: &Path) -> Result<(), String> {
    k8s_objects(root, "Deployment", "poms-worker").map(|_| ())
}

fn k8s_master_deployment(_: &Ctx, _: &str) -> Result<(), String> {
    k8s_objects(&workspace_root(), "Deployment", "poms-master").map(|_| ())
}

fn k8s_master_service_port(root: &Path) -> Result<(), String> {
    let services = k8s_objects(root, "Service", "poms-master")?;
    let has_port = services.iter().any(|s| {
        s["spec"]["ports"]
            .as_sequence()
            .is_some_and(|ports| ports.iter().any(|p| p["port"].as_u64() == Some(50051)))
    });
    if !has_port {
        return Err("the Service poms-master has no port 50051".into());
    }
    Ok(())
}

// -------------------------------------------------------------------------------------
// The tests

#[test]
fn every_docs_command_is_in_the_table() {
    let root = workspace_root();
    let commands = docs_commands(&root);
    assert!(
        commands.iter().any(|c| c.page == "README.md"),
        "no commands found in README.md's shell blocks: {commands:?}"
    );
    let problems = listing_problems(&commands, TABLE, &root);
    assert!(
        problems.is_empty(),
        "the docs' commands and the table of tests/tests/doc_commands.rs disagree:\n{}",
        problems.join("\n")
    );
}

#[test]
fn the_docs_commands_run() {
    let dir = temp_dir("doc-commands");
    let mut ctx = Ctx::new(dir.clone());
    let started = Instant::now();
    for entry in TABLE {
        let How::Run(steps) = &entry.how else {
            continue;
        };
        for step in *steps {
            let at = Instant::now();
            if let Err(e) = run_step(&mut ctx, entry.doc, step) {
                panic!(
                    "a command of the docs failed (the folder is kept: {}):\n{e}",
                    dir.display()
                );
            }
            eprintln!("{:5.1} s  {}", at.elapsed().as_secs_f64(), entry.doc);
        }
    }
    eprintln!(
        "all docs commands: {:.1} s",
        started.elapsed().as_secs_f64()
    );
    ctx.running.clear();
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn an_assignment_in_front_is_told_from_a_command() {
    assert!(starts_with_assignment(
        "POMS_REFIT_CACHE=dir poms-master run"
    ));
    assert!(!starts_with_assignment("poms-master run --set a=b"));
    assert!(!starts_with_assignment("=x poms-master"));
    assert!(!starts_with_assignment("./x=y"));
}

/// The reading rules, on a page made up for the purpose.
#[test]
fn shell_blocks_are_read_line_by_line() {
    let page = "\
Text with `poms-master run` inline is prose.

```sh
# a comment line
poms-master run --env striker2d     # trailing comment, with a quote's '
docker compose run --rm master poms-master submit \\
    --env bipedal-walker   --watch

sed -i \"s/a  #b/c/\" f   # the # inside quotes stays
```

```text
poms-master not-a-command
```

```bash
poms-worker --master http://MASTER:50051
```
";
    let texts: Vec<(usize, String)> = extract("page.md", page)
        .into_iter()
        .map(|c| (c.line, c.text))
        .collect();
    assert_eq!(
        texts,
        [
            (5, "poms-master run --env striker2d".to_owned()),
            (
                6,
                "docker compose run --rm master poms-master submit --env bipedal-walker --watch"
                    .to_owned()
            ),
            (9, "sed -i \"s/a  #b/c/\" f".to_owned()),
            (17, "poms-worker --master http://MASTER:50051".to_owned()),
        ]
    );
}

/// A page that gains a command fails the listing, naming the table to add it to; so does
/// an entry whose command no page has.
#[test]
fn an_unlisted_command_fails_the_listing() {
    let root = workspace_root();
    let mut commands = docs_commands(&root);
    commands.extend(extract(
        "docs/new.md",
        "```sh\npoms-master frobnicate --everything\n```\n",
    ));
    let problems = listing_problems(&commands, TABLE, &root);
    assert!(
        problems.iter().any(|p| p
            .starts_with("docs/new.md:2: `poms-master frobnicate --everything`")
            && p.contains("add it to the table in tests/tests/doc_commands.rs")),
        "{problems:?}"
    );
    // Drop a page's command: its table entry is stale.
    let dropped = TABLE[0].doc;
    let fewer: Vec<DocCommand> = commands.into_iter().filter(|c| c.text != dropped).collect();
    let problems = listing_problems(&fewer, TABLE, &root);
    assert!(
        problems
            .iter()
            .any(|p| p.contains(&format!("`{dropped}`")) && p.contains("on no docs page any more")),
        "{problems:?}"
    );
}

/// A command that fails, an output that lacks what is expected and an edit that no
/// longer matches its docs line are all failures of the run.
#[test]
fn a_failing_command_fails_the_run() {
    let dir = temp_dir("doc-commands-failing");
    let mut ctx = Ctx::new(dir.clone());
    let doc = "poms-master run --env striker2d --evals 20000 --out results/bad";
    let failing = wait(&[("--evals 20000", "--evals 0")], &[]);
    let error = run_step(&mut ctx, doc, &failing).expect_err("--evals 0 is refused");
    assert!(error.contains("failed: exit status"), "{error}");
    assert!(error.contains("evals"), "the error names the flag: {error}");

    let stale = wait(&[("--evals 30000", "--evals 300")], &[]);
    let error = run_step(&mut ctx, doc, &stale).expect_err("the edit does not match");
    assert!(error.contains("update the table"), "{error}");

    let unmet = wait(&[], &[Stdout("no such line")]);
    let error = run_step(&mut ctx, "poms-master --version", &unmet).expect_err("unmet");
    assert!(
        error.contains("its output has no `no such line`"),
        "{error}"
    );
    std::fs::remove_dir_all(&dir).ok();
}
