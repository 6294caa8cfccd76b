//! Records the build fingerprint that workers report to the master: the versions of the
//! crates that decide a rollout's bits (rapier, parry, nalgebra, glam) as Cargo.lock pins
//! them, and the target triple. Informative only: the master compares golden rollouts,
//! not strings, but a refusal that names both builds says where to look.

use std::path::Path;

/// Packages whose version can move a rollout's floating-point results.
const PHYSICS_CRATES: &[&str] = &["rapier2d", "rapier3d", "parry2d", "parry3d", "nalgebra"];

fn main() {
    let manifest_dir = std::env::var("CARGO_MANIFEST_DIR").unwrap_or_default();
    let lock = Path::new(&manifest_dir).join("../Cargo.lock");
    println!("cargo:rerun-if-changed={}", lock.display());
    let pinned = std::fs::read_to_string(&lock)
        .map(|text| pinned_versions(&text))
        .unwrap_or_else(|_| "crate versions unknown (no Cargo.lock)".to_owned());
    let target = std::env::var("TARGET").unwrap_or_else(|_| "unknown-target".to_owned());
    let version = std::env::var("CARGO_PKG_VERSION").unwrap_or_default();
    println!("cargo:rustc-env=POMS_BUILD_FINGERPRINT=poms-envs {version}, {pinned}, {target}");
}

/// `rapier2d 0.36.0, rapier3d 0.36.0, ...` from a Cargo.lock's `[[package]]` entries.
fn pinned_versions(lock: &str) -> String {
    let mut found = Vec::new();
    let mut name: Option<&str> = None;
    for line in lock.lines() {
        if let Some(value) = line.strip_prefix("name = ") {
            name = Some(value.trim_matches('"'));
        } else if let Some(value) = line.strip_prefix("version = ")
            && let Some(package) = name.take()
            && PHYSICS_CRATES.contains(&package)
        {
            found.push(format!("{package} {}", value.trim_matches('"')));
        }
    }
    found.sort();
    found.join(", ")
}
