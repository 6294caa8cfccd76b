//! Reading `log.mcap` back, keeping whatever a damaged or truncated file still holds.

use std::path::Path;

use poms_proto::v1;
use prost::Message as _;

use super::{LogError, topics};

/// Everything read from a log, in file order per channel.
#[derive(Debug, Clone, Default)]
pub struct LogContents {
    /// The spec record (`/spec`).
    pub spec: Option<v1::ExperimentSpecRecord>,
    /// `/evaluations`.
    pub evaluations: Vec<v1::EvaluationRecord>,
    /// `/policies`.
    pub policies: Vec<v1::PolicyRecord>,
    /// `/iterations`.
    pub iterations: Vec<v1::IterationMetrics>,
    /// `/manifold/refits`.
    pub refits: Vec<v1::ManifoldRefit>,
    /// Messages on channels this reader does not know (skipped).
    pub unknown_messages: u64,
    /// Why reading stopped before a clean end of file, if it did: the file is truncated
    /// or damaged, and everything above was read before that point.
    pub damage: Option<String>,
}

/// Reads the log at `path` (see [`read_log`]).
pub fn read_log_file(path: &Path) -> Result<LogContents, LogError> {
    let bytes = std::fs::read(path).map_err(|source| LogError::Io {
        path: path.to_owned(),
        source,
    })?;
    read_log(&bytes)
}

/// Reads a log from its bytes, streaming from the start.
///
/// Fails only when `bytes` is not an MCAP file at all. A truncated or damaged file yields
/// every message read before the damage (the messages of every complete, intact chunk
/// before it; chunk CRCs are checked) and says what stopped the reading in
/// [`LogContents::damage`].
pub fn read_log(bytes: &[u8]) -> Result<LogContents, LogError> {
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(LogError::NotMcap);
    }
    let mut contents = LogContents::default();
    let stream =
        match mcap::MessageStream::new_with_options(bytes, mcap::read::Options::ValidateChunkCrcs.into()) {
            Ok(stream) => stream,
            Err(error) => {
                contents.damage = Some(error.to_string());
                return Ok(contents);
            }
        };
    for message in stream {
        let message = match message {
            Ok(message) => message,
            Err(error) => {
                contents.damage = Some(error.to_string());
                break;
            }
        };
        let data: &[u8] = &message.data;
        let decoded = match message.channel.topic.as_str() {
            topics::SPEC => v1::ExperimentSpecRecord::decode(data).map(|m| {
                contents.spec.get_or_insert(m);
            }),
            topics::EVALUATIONS => {
                v1::EvaluationRecord::decode(data).map(|m| contents.evaluations.push(m))
            }
            topics::POLICIES => v1::PolicyRecord::decode(data).map(|m| contents.policies.push(m)),
            topics::ITERATIONS => {
                v1::IterationMetrics::decode(data).map(|m| contents.iterations.push(m))
            }
            topics::REFITS => v1::ManifoldRefit::decode(data).map(|m| contents.refits.push(m)),
            _ => {
                contents.unknown_messages += 1;
                Ok(())
            }
        };
        if let Err(error) = decoded {
            contents.damage = Some(format!(
                "message {} on {} does not decode: {error}",
                message.sequence, message.channel.topic
            ));
            break;
        }
    }
    Ok(contents)
}
