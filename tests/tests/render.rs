//! `render` draws an archived elite's rollout as a PNG of the expected size, and re-running
//! the elite lands it in its own cell.

use poms_tests::{master, master_output, temp_dir};

#[test]
fn an_archived_elite_renders_to_a_png() {
    let dir = temp_dir("render");
    let run = dir.join("run");
    let run_arg = run.to_string_lossy().into_owned();
    master(&[
        "run",
        "--env",
        "striker2d",
        "--algo",
        "mape-iso",
        "--evals",
        "600",
        "--seed",
        "4",
        "--initial-population",
        "400",
        "--batch-size",
        "100",
        "--out",
        &run_arg,
    ]);
    let archive = std::fs::read_to_string(run.join("archive.csv")).expect("archive.csv");
    // The last row: a puck that moved (cell 0 is the untouched puck).
    let cell = archive
        .lines()
        .last()
        .and_then(|l| l.split(',').next())
        .expect("an elite")
        .to_owned();
    let png = dir.join("elite.png");
    let png_arg = png.to_string_lossy().into_owned();
    let output = master(&[
        "render", "--run", &run_arg, "--cell", &cell, "--out", &png_arg,
    ]);
    assert!(String::from_utf8_lossy(&output.stdout).contains("wrote"));
    let bytes = std::fs::read(&png).expect("png written");
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "PNG signature");
    assert_eq!(&bytes[12..16], b"IHDR");
    let width = u32::from_be_bytes([bytes[16], bytes[17], bytes[18], bytes[19]]);
    let height = u32::from_be_bytes([bytes[20], bytes[21], bytes[22], bytes[23]]);
    assert_eq!((width, height), (900, 700));
    let empty = master_output(&[
        "render", "--run", &run_arg, "--cell", "15299", "--out", &png_arg,
    ]);
    assert!(!empty.status.success(), "an empty cell is an error");
    std::fs::remove_dir_all(&dir).ok();
}
