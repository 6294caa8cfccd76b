//! The experiment log: one MCAP file per run (`log.mcap` in the results folder).
//!
//! Protobuf messages of `poms/v1/log.proto` on five channels (`/spec`, `/evaluations`,
//! `/policies`, `/iterations`, `/manifold/refits`), each with the `poms.v1`
//! FileDescriptorSet registered as its schema, in Zstd-compressed chunks, so standard
//! MCAP tooling (Foxglove Studio, the `mcap` CLI) can read and plot it.
//!
//! - [`LogWriter`]: an [`crate::driver::Observer`] that writes the log as the run goes;
//!   [`crate::results::run_into`] adds one to every run.
//! - [`read_log`]: reads a log back, tolerating a truncated or damaged tail (it keeps
//!   every message of every complete chunk and says why it stopped).
//! - [`replay()`]: rebuilds `spec.toml`, `coverage.csv` and the archive export from a log
//!   alone, and re-runs logged elites to check they land in their logged cells.
//! - [`lineage()`]: tallies where a run's parameter-space children come from, loop by loop,
//!   and re-scores each refit's archive under the refit's logged weights.

pub mod lineage;
mod reader;
pub mod replay;
mod writer;

/// An MCAP channel as our writers use it: its id and the sequence number of its next
/// message (counted from 0, as readers expect per channel).
#[derive(Debug, Clone, Copy)]
pub(crate) struct SequencedChannel {
    pub(crate) id: u16,
    sequence: u32,
}

impl SequencedChannel {
    /// A channel that has sent nothing yet.
    pub(crate) fn new(id: u16) -> Self {
        Self { id, sequence: 0 }
    }

    /// The header of the channel's next message, logged and published at `time_ns`.
    pub(crate) fn next_header(&mut self, time_ns: u64) -> mcap::records::MessageHeader {
        let header = mcap::records::MessageHeader {
            channel_id: self.id,
            sequence: self.sequence,
            log_time: time_ns,
            publish_time: time_ns,
        };
        self.sequence = self.sequence.wrapping_add(1);
        header
    }
}

pub use lineage::{Lineage, lineage};
pub use reader::{
    LogContents, LogMessage, ReadEnd, read_log, read_log_file, read_spec_record, stream_log,
    stream_log_file,
};
pub use replay::{ReplayError, ReplayOptions, ReplayReport, replay};
pub use writer::{LOG_FILE, LogOptions, LogWriter, refit_record};

/// Channel topics of the log.
pub mod topics {
    /// [`poms_proto::v1::ExperimentSpecRecord`], once, first.
    pub const SPEC: &str = "/spec";
    /// [`poms_proto::v1::EvaluationRecord`], one per evaluation.
    pub const EVALUATIONS: &str = "/evaluations";
    /// [`poms_proto::v1::PolicyRecord`], one per inserted (or, optionally, every) policy.
    pub const POLICIES: &str = "/policies";
    /// [`poms_proto::v1::IterationMetrics`], one per iteration.
    pub const ITERATIONS: &str = "/iterations";
    /// [`poms_proto::v1::ManifoldRefit`], one per refit.
    pub const REFITS: &str = "/manifold/refits";
}

/// Why a log could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// The failure.
        source: std::io::Error,
    },
    /// The MCAP library failed while writing.
    #[error("writing the MCAP log: {0}")]
    Mcap(#[from] mcap::McapError),
    /// The file does not start with the MCAP magic bytes.
    #[error("not an MCAP file (it does not start with the MCAP magic bytes)")]
    NotMcap,
    /// The log cannot be continued from a checkpoint.
    #[error("resuming the log: {0}")]
    Resume(String),
    /// The file is MCAP but holds no readable experiment spec.
    #[error("not a PoMS experiment log: {0}")]
    NotPomsLog(String),
    /// The log thread stopped.
    #[error("writing the log: {0}")]
    Writer(String),
}
