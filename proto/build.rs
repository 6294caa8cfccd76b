//! Compiles `poms/v1/*.proto` with a vendored `protoc`, so no system install is needed,
//! and writes the FileDescriptorSet that MCAP logs register as their schema.

use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let protos = [
        "poms/v1/evaluation.proto",
        "poms/v1/worker.proto",
        "poms/v1/experiments.proto",
        "poms/v1/log.proto",
        "poms/v1/checkpoint.proto",
        "poms/v1/refit.proto",
    ];
    for proto in protos {
        println!("cargo:rerun-if-changed={proto}");
    }
    let protoc = match std::env::var_os("PROTOC") {
        Some(path) => PathBuf::from(path),
        None => protoc_bin_vendored::protoc_bin_path()?,
    };
    let out_dir = PathBuf::from(std::env::var("OUT_DIR")?);
    let mut prost_config = prost_build::Config::new();
    prost_config.protoc_executable(protoc);
    tonic_prost_build::configure()
        .file_descriptor_set_path(out_dir.join("poms_v1_descriptor.bin"))
        // Batches are cloned for every (re-)send; `Bytes` makes that a reference count.
        .bytes(".poms.v1.EvaluationBatch.params")
        .bytes(".poms.v1.RefitJob.rows")
        .compile_with_config(prost_config, &protos, &["."])?;
    Ok(())
}
