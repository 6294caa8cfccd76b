//! Renders every figure from synthetic run folders and checks the files.

use std::path::Path;

use poms_envs::EnvKind;

use super::*;
use crate::config::{Algo, ExperimentSpec};
use crate::driver::IterationRecord;
use crate::output::CoverageCsv;

/// Writes a synthetic run: spec.toml (by the real serializer for known algorithms, by
/// hand for others), coverage.csv by the real writer, archive.csv by hand.
fn synthetic_run(root: &Path, algo: &str, seed: u64, gain: f64, latent: bool) {
    let dir = root.join(format!("striker2d-{algo}-seed{seed}"));
    std::fs::create_dir_all(&dir).expect("dir");
    let evals = 4000u64;
    let spec_text = match algo.parse::<Algo>() {
        Ok(known) => {
            let spec = ExperimentSpec::paper(EnvKind::Striker2d, known, evals, seed);
            toml::to_string(&spec).expect("spec")
        }
        // An algorithm from another branch: only the fields a report reads, plus one more.
        Err(_) => format!(
            "env = \"striker2d\"\nalgo = \"{algo}\"\nseed = {seed}\ntask_seed = {seed}\nevals = {evals}\nlatent_size = 50\n"
        ),
    };
    std::fs::write(dir.join("spec.toml"), spec_text).expect("spec");
    let cells = EnvKind::Striker2d.spec().cell_count();
    let mut csv = CoverageCsv::create(&dir.join("coverage.csv")).expect("csv");
    let mut filled = 0usize;
    let mut evaluations = 0u64;
    let mut iteration = 0u64;
    while evaluations < evals {
        evaluations += 200;
        let progress = evaluations as f64 / evals as f64;
        let target = ((1.0 - (-3.0 * progress).exp()) * gain * cells as f64) as usize;
        let new_cells = target.saturating_sub(filled);
        filled = filled.max(target);
        // Like the real writers: latent methods log a share below 1, mape-iso a constant 1.
        let share = if latent {
            Some(0.8 - 0.5 * progress + 0.01 * seed as f64)
        } else if algo == "mape-iso" {
            Some(1.0)
        } else {
            None
        };
        csv.write(&IterationRecord {
            evaluations,
            loop_index: iteration / 5,
            iteration,
            filled,
            coverage: filled as f64 / cells as f64,
            new_cells,
            replaced: 3,
            failed: 0,
            parameter_space_share: if iteration < 2 { None } else { share },
            refit: None,
        })
        .expect("row");
        iteration += 1;
    }
    // Fill `filled` cells spread over the grid (wall_class × puck_x × puck_y = 17 × 30 × 30).
    let mut text =
        String::from("cell,wall_class_bin,puck_x_bin,puck_y_bin,wall_class,puck_x,puck_y\n");
    let step = cells / filled.max(1);
    for k in 0..filled {
        let cell = (k * step + seed as usize) % cells;
        let (class, rest) = (cell / 900, cell % 900);
        let (x, y) = (rest / 30, rest % 30);
        text.push_str(&format!("{cell},{class},{x},{y},{class},0.1,0.2\n"));
    }
    std::fs::write(dir.join("archive.csv"), text).expect("archive");
    std::fs::write(dir.join("archive_params.f32"), []).expect("params");
}

fn png_size(path: &Path) -> (u32, u32) {
    let bytes = std::fs::read(path).expect("png");
    assert_eq!(
        &bytes[..8],
        b"\x89PNG\r\n\x1a\n",
        "{} is not a PNG",
        path.display()
    );
    assert_eq!(
        &bytes[12..16],
        b"IHDR",
        "{}: first chunk is not IHDR",
        path.display()
    );
    let be = |i: usize| u32::from_be_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
    (be(16), be(20))
}

fn check_svg(path: &Path, (w, h): (u32, u32)) {
    let text = std::fs::read_to_string(path).expect("svg");
    let start = text
        .find("<svg")
        .unwrap_or_else(|| panic!("{}: no <svg", path.display()));
    let open = &text[start..start + text[start..].find('>').expect("svg tag closes")];
    assert!(open.contains(&format!("width=\"{w}\"")), "{open}");
    assert!(open.contains(&format!("height=\"{h}\"")), "{open}");
    assert!(
        text.trim_end().ends_with("</svg>"),
        "{}: not closed",
        path.display()
    );
    // XML-ish: every `<` starts a tag that is closed by a `>`.
    assert_eq!(text.matches('<').count(), text.matches('>').count());
}

#[test]
fn renders_every_figure_and_the_table_from_synthetic_runs() {
    let dir = tempfile::tempdir().expect("temp dir");
    let runs = dir.path().join("runs");
    // Nested folders are found too.
    let nested = runs.join("batch-a");
    for seed in 1..=5 {
        synthetic_run(&runs, "mape-iso", seed, 0.30 + 0.01 * seed as f64, false);
        synthetic_run(&nested, "poms", seed, 0.40 + 0.01 * seed as f64, true);
        synthetic_run(&runs, "ps-uniform", seed, 0.20 + 0.005 * seed as f64, false);
    }
    let out = dir.path().join("report");
    let summary = build_report(&[runs], &out, &ReportOptions::default()).expect("report");
    assert_eq!(summary.runs, 15);

    let coverage = out.join("coverage-striker2d.png");
    assert_eq!(png_size(&coverage), plots::COVERAGE_SIZE);
    check_svg(&out.join("coverage-striker2d.svg"), plots::COVERAGE_SIZE);
    let heatmap = out.join("heatmap-striker2d.png");
    assert_eq!(png_size(&heatmap), plots::heatmap_size(3));
    check_svg(&out.join("heatmap-striker2d.svg"), plots::heatmap_size(3));

    let md = std::fs::read_to_string(out.join("report.md")).expect("report.md");
    assert!(md.contains("## striker2d"), "{md}");
    // poms beats mape-iso on all 5 seeds: U = 25, exact p = 1/252.
    let poms = md
        .lines()
        .find(|l| l.starts_with("| poms †"))
        .expect("poms row");
    assert!(poms.contains("| 0.0040 | 25 | exact |"), "{poms}");
    let ps = md
        .lines()
        .find(|l| l.starts_with("| ps-uniform |"))
        .expect("ps row");
    assert!(ps.contains("| 1.0000 | 0 | exact |"), "{ps}");
    assert!(md.contains("| mape-iso | 5 | 4000 |"), "{md}");
    // The mixing ratio by loop, for the latent method only: loop 0's logged iterations
    // (2, 3, 4 at 600, 800, 1000 evaluations) average 0.70 + 0.01 · seed.
    assert!(md.contains("| loop | poms |"), "{md}");
    assert!(md.contains("| 0 | 0.730 (0.710–0.750) |"), "{md}");

    // A copy for looking at by eye: POMS_REPORT_KEEP=DIR keeps the figures.
    if let Ok(keep) = std::env::var("POMS_REPORT_KEEP") {
        let keep = Path::new(&keep);
        std::fs::create_dir_all(keep).expect("keep dir");
        for f in &summary.files {
            if let Some(name) = f.file_name() {
                std::fs::copy(f, keep.join(name)).expect("copy");
            }
        }
    }
}

#[test]
fn kept_timings_give_the_timing_table_the_refit_cost_line_and_timing_csv() {
    let dir = tempfile::tempdir().expect("temp dir");
    let runs = dir.path().join("runs");
    // Two seeds whose refits cost exactly 5 ms + 40 µs per policy per epoch, and a run
    // without timings.
    for seed in 1..=2u64 {
        synthetic_run(&runs, "poms", seed, 0.4, true);
        let key = timing::RunKey {
            env: "striker2d",
            algo: "poms",
            seed,
        };
        let refits: Vec<timing::RefitTime> =
            [(1u64, 100u64 * seed, 400u64), (2, 700 * seed, 20_000)]
                .iter()
                .map(|&(loop_index, rows, epochs)| timing::RefitTime {
                    loop_index,
                    rows,
                    epochs,
                    seconds: epochs as f64 * (0.005 + 40e-6 * rows as f64),
                })
                .collect();
        let kept = timing::RunTiming {
            wall_seconds: 3600.0,
            refits,
            partial: false,
        };
        let mut text = format!("{}\n", timing::TIMING_HEADER);
        timing::write_timing_lines(&mut text, key, &kept);
        let folder = runs.join(format!("striker2d-poms-seed{seed}"));
        std::fs::write(folder.join(timing::TIMING_FILE), text).expect("kept");
    }
    synthetic_run(&runs, "mape-iso", 1, 0.3, false);
    let out = dir.path().join("report");
    let summary = build_report(&[runs], &out, &ReportOptions::default()).expect("report");
    assert_eq!(summary.runs, 3);
    let figure = out.join("refit-cost-striker2d.png");
    assert_eq!(png_size(&figure), plots::REFIT_COST_SIZE);
    check_svg(
        &out.join("refit-cost-striker2d.svg"),
        plots::REFIT_COST_SIZE,
    );
    let md = std::fs::read_to_string(out.join("report.md")).expect("report.md");
    assert!(
        md.contains("Refit cost: 5.00 ms + 40.0 µs per policy"),
        "{md}"
    );
    assert!(
        md.contains("over 4 refits of at least 10 epochs, 100–1400 policies"),
        "{md}"
    );
    // 20,000 × (5 ms + 40 µs × 1400) = 1,220 s.
    assert!(md.contains("on 1400 policies ≈ 20.3 min"), "{md}");
    // Seed 2: 400 × 0.013 + 20,000 × 0.061 = 1,225.2 s of 3,600.
    let row = md
        .lines()
        .find(|l| l.starts_with("| poms | 2 |"))
        .expect("timing row");
    assert_eq!(
        row,
        "| poms | 2 | 1.00 h | 2 | 20400 | 20.4 min | 34.0% | 1400 |"
    );
    assert!(
        // Only its coverage row: no timing row for a run without timings.
        md.lines()
            .filter(|l| l.starts_with("| mape-iso | 1 | "))
            .count()
            == 1,
        "{md}"
    );
    // The report's own timing.csv holds both runs and reads back as a kept file.
    let csv = std::fs::read_to_string(out.join(timing::TIMING_FILE)).expect("timing.csv");
    assert_eq!(csv.lines().count(), 1 + 2 * 3, "{csv}");
    let copy = dir.path().join("copy");
    std::fs::create_dir_all(&copy).expect("dir");
    std::fs::write(copy.join(timing::TIMING_FILE), &csv).expect("copy");
    let key = timing::RunKey {
        env: "striker2d",
        algo: "poms",
        seed: 2,
    };
    let back = timing::read_timing(&copy, key)
        .expect("reads")
        .expect("has seed 2");
    assert_eq!(back.last_rows(), 1400);
    assert_eq!(back.wall_seconds, 3600.0);
}

#[test]
fn figures_without_latent_methods_or_baseline_still_render() {
    let dir = tempfile::tempdir().expect("temp dir");
    let runs = dir.path().join("runs");
    synthetic_run(&runs, "ps-glorot", 3, 0.2, false);
    let out = dir.path().join("report");
    let summary = build_report(&[runs], &out, &ReportOptions::default()).expect("report");
    assert_eq!(
        png_size(&out.join("coverage-striker2d.png")),
        plots::COVERAGE_SIZE_SINGLE
    );
    assert_eq!(
        png_size(&out.join("heatmap-striker2d.png")),
        plots::heatmap_size(1)
    );
    assert!(summary.notes.iter().any(|n| n.contains("single seed")));
    let md = std::fs::read_to_string(out.join("report.md")).expect("report.md");
    assert!(md.contains("no `mape-iso` runs"), "{md}");
}

#[test]
fn projection_counts_cells_along_the_collapsed_axis() {
    let grid = EnvKind::Striker2d.spec().grid;
    assert_eq!(
        projection_axes("striker2d", grid, None).expect("axes"),
        (1, 2)
    );
    let wanted = ("wall_class".to_owned(), "puck_y".to_owned());
    assert_eq!(
        projection_axes("striker2d", grid, Some(&wanted)).expect("axes"),
        (0, 2)
    );
    let same = ("puck_y".to_owned(), "puck_y".to_owned());
    assert!(projection_axes("striker2d", grid, Some(&same)).is_err());
    let cells = vec![vec![0, 3, 4], vec![5, 3, 4], vec![1, 0, 29]];
    let counts = project(&cells, grid, 1, 2);
    assert_eq!(counts.len(), 30);
    assert_eq!(counts[3][4], 2);
    assert_eq!(counts[0][29], 1);
    assert_eq!(counts.iter().flatten().sum::<u32>(), 3);
}

#[test]
fn no_runs_is_an_error() {
    let dir = tempfile::tempdir().expect("temp dir");
    let err = build_report(
        &[dir.path().to_path_buf()],
        &dir.path().join("r"),
        &ReportOptions::default(),
    )
    .expect_err("no runs");
    assert!(matches!(err, ReportError::NoRuns(_)));
}

#[test]
fn a_manifold_variant_is_reported_apart_from_the_default() {
    let root = std::env::temp_dir().join(format!("poms-report-variant-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let write = |name: &str, spec: &ExperimentSpec| {
        let dir = root.join(name);
        std::fs::create_dir_all(&dir).expect("dir");
        std::fs::write(dir.join("spec.toml"), toml::to_string(spec).expect("spec")).expect("spec");
        dir
    };
    let plain = ExperimentSpec::paper(EnvKind::Striker2d, Algo::Poms, 4000, 1);
    let mut authors = plain.clone();
    authors.manifold.schedule = crate::config::TrainSchedule::Authors;
    authors.manifold.mixing_errors = crate::config::MixingErrors::AtInsertion;
    let mut iso = ExperimentSpec::paper(EnvKind::Striker2d, Algo::MapeIso, 4000, 1);
    iso.manifold.schedule = crate::config::TrainSchedule::Fast;
    let label = |dir: &Path| runs::read_spec_fields(dir).expect("reads").1;
    assert_eq!(label(&write("plain", &plain)), "poms");
    assert_eq!(
        label(&write("authors", &authors)),
        "poms [authors, at-insertion]"
    );
    // Algorithms that learn nothing ignore the manifold table.
    assert_eq!(label(&write("iso", &iso)), "mape-iso");
    // MAPE-Iso's own width is named when it is not the paper's; other algorithms ignore it.
    let mut narrow = iso.clone();
    narrow.sigma = 0.01;
    assert_eq!(label(&write("narrow", &narrow)), "mape-iso [σ 0.01]");
    let mut whole = iso.clone();
    whole.sigma = 1.0;
    let dir = write("whole", &whole);
    let text = std::fs::read_to_string(dir.join("spec.toml")).expect("spec");
    assert!(text.contains("sigma = 1.0\n"), "{text}");
    std::fs::write(
        dir.join("spec.toml"),
        text.replace("sigma = 1.0", "sigma = 1"),
    )
    .expect("spec");
    assert_eq!(label(&dir), "mape-iso [σ 1]");
    let mut uniform = ExperimentSpec::paper(EnvKind::Striker2d, Algo::PsUniform, 4000, 1);
    uniform.sigma = 0.01;
    assert_eq!(label(&write("uniform", &uniform)), "ps-uniform");
    // Numbers given in the manifold table are named too; a default one is not.
    let mut sized = plain.clone();
    sized.manifold.sigma_theta = Some(0.05);
    sized.manifold.latent_size = Some(20);
    sized.manifold.test_share = 0.3;
    assert_eq!(label(&write("sized", &sized)), "poms [σ_Θ 0.05, latent 20]");
    let mut wide = plain.clone();
    wide.manifold.hidden_size = 50;
    assert_eq!(label(&write("wide", &wide)), "poms [hidden 50]");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn runs_of_two_settings_or_one_seed_twice_are_not_pooled() {
    let report = |root: &Path| {
        build_report(
            &[root.to_path_buf()],
            &root.join("report"),
            &ReportOptions::default(),
        )
    };
    let problem = |root: &Path| match report(root) {
        Err(ReportError::Pooled { problem, .. }) => problem,
        other => panic!("{other:?}"),
    };
    // The same seed twice (a copy of a run, or two budgets of one).
    let dir = tempfile::tempdir().expect("temp dir");
    synthetic_run(&dir.path().join("a"), "mape-iso", 1, 0.1, false);
    synthetic_run(&dir.path().join("b"), "mape-iso", 1, 0.1, false);
    assert_eq!(problem(dir.path()), "both are seed 1");

    // Two seeds of two schedules.
    let dir = tempfile::tempdir().expect("temp dir");
    for seed in [1, 2] {
        synthetic_run(dir.path(), "poms", seed, 0.1, true);
    }
    let mut other = ExperimentSpec::paper(EnvKind::Striker2d, Algo::Poms, 4000, 2);
    other.iterations_per_loop = 20;
    std::fs::write(
        dir.path().join("striker2d-poms-seed2/spec.toml"),
        toml::to_string(&other).expect("spec"),
    )
    .expect("spec");
    assert_eq!(
        problem(dir.path()),
        "`iterations_per_loop` is 100 in the one and 20 in the other"
    );
    // Apart from that, seeds of one setting are pooled, whatever their budgets.
    other.iterations_per_loop = 100;
    other.evals = 8000;
    std::fs::write(
        dir.path().join("striker2d-poms-seed2/spec.toml"),
        toml::to_string(&other).expect("spec"),
    )
    .expect("spec");
    let summary = report(dir.path()).expect("pooled");
    assert_eq!(summary.runs, 2);
}

#[test]
fn the_parameter_table_reads_each_archive_and_notes_one_of_another_width() {
    let dir = tempfile::tempdir().expect("temp dir");
    let runs = dir.path().join("runs");
    synthetic_run(&runs, "mape-iso", 1, 0.30, false);
    synthetic_run(&runs, "mape-iso", 2, 0.31, false);
    let width = EnvKind::Striker2d.spec().param_count();
    // Seed 1: two elites, every parameter 0.5 in the one and -2 in the other.
    std::fs::write(
        runs.join("striker2d-mape-iso-seed1/archive.csv"),
        "cell,wall_class_bin,puck_x_bin,puck_y_bin,wall_class,puck_x,puck_y\n\
         0,0,0,0,0,0.1,0.2\n1,0,0,1,0,0.1,0.2\n",
    )
    .expect("archive");
    let params: Vec<u8> = std::iter::repeat_n(0.5f32, width)
        .chain(std::iter::repeat_n(-2.0f32, width))
        .flat_map(f32::to_le_bytes)
        .collect();
    std::fs::write(
        runs.join("striker2d-mape-iso-seed1/archive_params.f32"),
        params,
    )
    .expect("params");
    // Seed 2: half a policy.
    std::fs::write(
        runs.join("striker2d-mape-iso-seed2/archive_params.f32"),
        vec![0u8; 2 * width],
    )
    .expect("params");
    let out = dir.path().join("report");
    let summary = build_report(&[runs], &out, &ReportOptions::default()).expect("report");
    let md = std::fs::read_to_string(out.join("report.md")).expect("report.md");
    let median_norm = 1.25 * (width as f64).sqrt();
    let row = format!("| mape-iso | 1 | 2 | 1.250 | 2.0 | {median_norm:.1} |");
    assert!(md.contains(&row), "no `{row}` in\n{md}");
    let table = &md[md.find("Final archives' parameters").expect("the table")..];
    assert!(!table.contains("| mape-iso | 2 | "), "{md}");
    assert!(
        summary
            .notes
            .iter()
            .any(|n| n.contains("seed2/archive_params.f32")
                && n.contains("left out of the parameter table")),
        "{:?}",
        summary.notes
    );
}
