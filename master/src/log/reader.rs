//! Reading `log.mcap` back, keeping whatever a damaged or truncated file still holds.

use std::collections::HashMap;
use std::path::Path;

use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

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

/// Largest record (or decompressed chunk) the reader accepts: far above anything the
/// writer makes (chunks of about 1 MiB), and a bound on what a corrupted length field
/// can make it allocate.
const RECORD_LENGTH_LIMIT: usize = 256 << 20;

/// Reads a log from its bytes, streaming from the start.
///
/// Fails only when `bytes` is not an MCAP file at all. A truncated or damaged file yields
/// every message read before the damage (the messages of every complete, intact chunk
/// before it: each chunk's CRC is checked before any of its messages is taken) and says
/// what stopped the reading in [`LogContents::damage`]. Reading ends at the data end
/// record; the summary section is not needed.
pub fn read_log(bytes: &[u8]) -> Result<LogContents, LogError> {
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(LogError::NotMcap);
    }
    let mut contents = LogContents::default();
    let mut topics_by_channel: HashMap<u16, String> = HashMap::new();
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(RECORD_LENGTH_LIMIT),
    );
    let mut rest = bytes;
    let mut clean_end = false;
    while let Some(event) = reader.next_event() {
        let (opcode, data) = match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let take = need.min(rest.len());
                reader.insert(take).copy_from_slice(&rest[..take]);
                reader.notify_read(take);
                rest = &rest[take..];
                continue;
            }
            Ok(LinearReadEvent::Record { opcode, data }) => (opcode, data),
            Err(error) => {
                contents.damage = Some(describe(&error));
                break;
            }
        };
        let record = match mcap::parse_record(opcode, data) {
            Ok(record) => record,
            Err(error) => {
                contents.damage = Some(describe(&error));
                break;
            }
        };
        match record {
            Record::Channel(channel) => {
                topics_by_channel.insert(channel.id, channel.topic);
            }
            Record::Message { header, data } => {
                let Some(topic) = topics_by_channel.get(&header.channel_id) else {
                    contents.damage = Some(format!(
                        "message {} is on channel {}, which was never declared",
                        header.sequence, header.channel_id
                    ));
                    break;
                };
                if let Err(error) = contents.take(topic, &data) {
                    contents.damage = Some(format!(
                        "message {} on {topic} does not decode: {error}",
                        header.sequence
                    ));
                    break;
                }
            }
            Record::DataEnd(_) => {
                clean_end = true;
                break;
            }
            _ => {}
        }
    }
    if !clean_end && contents.damage.is_none() {
        contents.damage = Some("the file ends before its data end record".to_owned());
    }
    Ok(contents)
}

fn describe(error: &mcap::McapError) -> String {
    match error {
        mcap::McapError::UnexpectedEof => {
            "the file ends in the middle of a record (truncated)".to_owned()
        }
        other => other.to_string(),
    }
}

impl LogContents {
    fn take(&mut self, topic: &str, data: &[u8]) -> Result<(), prost::DecodeError> {
        match topic {
            topics::SPEC => {
                let spec = v1::ExperimentSpecRecord::decode(data)?;
                self.spec.get_or_insert(spec);
            }
            topics::EVALUATIONS => self.evaluations.push(v1::EvaluationRecord::decode(data)?),
            topics::POLICIES => self.policies.push(v1::PolicyRecord::decode(data)?),
            topics::ITERATIONS => self.iterations.push(v1::IterationMetrics::decode(data)?),
            topics::REFITS => self.refits.push(v1::ManifoldRefit::decode(data)?),
            _ => self.unknown_messages += 1,
        }
        Ok(())
    }
}
