//! Reading `log.mcap` back, keeping whatever a damaged or truncated file still holds.
//!
//! [`stream_log`] hands each decoded message to a visitor as it is read (constant memory,
//! for replaying logs of millions of evaluations); [`read_log`] collects them all.

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::Path;

use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use poms_proto::v1;
use prost::Message as _;

use super::{LogError, topics};

/// One decoded message of the log.
#[derive(Debug, Clone)]
pub enum LogMessage {
    /// `/spec`.
    Spec(v1::ExperimentSpecRecord),
    /// `/evaluations`.
    Evaluation(v1::EvaluationRecord),
    /// `/policies`.
    Policy(v1::PolicyRecord),
    /// `/iterations`.
    Iteration(v1::IterationMetrics),
    /// `/manifold/refits`.
    Refit(v1::ManifoldRefit),
}

/// How a streamed read ended.
#[derive(Debug, Clone, Default)]
pub struct ReadEnd {
    /// Messages on channels this reader does not know (skipped).
    pub unknown_messages: u64,
    /// Why reading stopped before the data end record, if it did: the file is truncated
    /// or damaged, and every message before that point was read.
    pub damage: Option<String>,
}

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

/// Reads the whole log at `path` into memory (see [`stream_log`]).
pub fn read_log_file(path: &Path) -> Result<LogContents, LogError> {
    let bytes = std::fs::read(path).map_err(|source| LogError::Io {
        path: path.to_owned(),
        source,
    })?;
    read_log(&bytes)
}

/// Reads a whole log from its bytes (see [`stream_log`]).
pub fn read_log(bytes: &[u8]) -> Result<LogContents, LogError> {
    let mut contents = LogContents::default();
    let end = stream_log(bytes, Path::new("<bytes>"), |message| {
        match message {
            LogMessage::Spec(spec) => {
                contents.spec.get_or_insert(spec);
            }
            LogMessage::Evaluation(m) => contents.evaluations.push(m),
            LogMessage::Policy(m) => contents.policies.push(m),
            LogMessage::Iteration(m) => contents.iterations.push(m),
            LogMessage::Refit(m) => contents.refits.push(m),
        }
        Ok::<(), LogError>(())
    })?;
    contents.unknown_messages = end.unknown_messages;
    contents.damage = end.damage;
    Ok(contents)
}

/// The spec record that opens the log at `path`, if the file holds one (reading stops
/// at the first `/spec` message).
pub fn read_spec_record(path: &Path) -> Option<v1::ExperimentSpecRecord> {
    let file = File::open(path).ok()?;
    let mut found = None;
    stream_raw::<LogError>(BufReader::new(file), path, |raw| {
        if raw.topic != topics::SPEC {
            return Ok(Flow::Continue);
        }
        found = v1::ExperimentSpecRecord::decode(raw.data).ok();
        Ok(Flow::Stop("the spec record was all that was wanted".into()))
    })
    .ok()?;
    found
}

/// Opens the log at `path` and streams it (see [`stream_log`]).
pub fn stream_log_file<E: From<LogError>>(
    path: &Path,
    visit: impl FnMut(LogMessage) -> Result<(), E>,
) -> Result<ReadEnd, E> {
    let file = File::open(path).map_err(|source| LogError::Io {
        path: path.to_owned(),
        source,
    })?;
    stream_log(BufReader::with_capacity(1 << 20, file), path, visit)
}

/// Largest record (or decompressed chunk) the reader accepts: far above anything the
/// writer makes (chunks of about 1 MiB), and a bound on what a corrupted length field
/// can make it allocate.
const RECORD_LENGTH_LIMIT: usize = 256 << 20;

/// Streams a log from `source` (named `path` in errors), handing each message to `visit`
/// in file order; a visitor error stops the reading and is returned.
///
/// Fails only when the source is not an MCAP file at all or cannot be read. A truncated
/// or damaged file yields every message before the damage (the messages of every
/// complete, intact chunk before it: each chunk's CRC is checked before any of its
/// messages is handed out) and says what stopped the reading in [`ReadEnd::damage`].
/// Reading ends at the data end record; the summary section is not needed.
pub fn stream_log<E: From<LogError>>(
    source: impl Read,
    path: &Path,
    mut visit: impl FnMut(LogMessage) -> Result<(), E>,
) -> Result<ReadEnd, E> {
    let mut unknown_messages = 0;
    let mut end = stream_raw::<E>(source, path, |raw| {
        match decode(raw.topic, raw.data) {
            Ok(Some(message)) => visit(message)?,
            Ok(None) => unknown_messages += 1,
            Err(error) => {
                return Ok(Flow::Stop(format!(
                    "message {} on {} does not decode: {error}",
                    raw.header.sequence, raw.topic
                )));
            }
        }
        Ok(Flow::Continue)
    })?;
    end.unknown_messages = unknown_messages;
    Ok(end)
}

/// One message as it is in the file, before decoding.
#[derive(Debug)]
pub(crate) struct RawMessage<'a> {
    /// Its channel's topic.
    pub topic: &'a str,
    /// Channel id, sequence and times.
    pub header: &'a mcap::records::MessageHeader,
    /// The encoded message.
    pub data: &'a [u8],
}

/// Whether [`stream_raw`] goes on after a message.
#[derive(Debug)]
pub(crate) enum Flow {
    /// Read the next message.
    Continue,
    /// Stop here: the log is damaged at this message, for the reason given.
    Stop(String),
}

/// [`stream_log`] without decoding: every message of every intact chunk, in file order.
pub(crate) fn stream_raw<E: From<LogError>>(
    mut source: impl Read,
    path: &Path,
    mut visit: impl FnMut(RawMessage<'_>) -> Result<Flow, E>,
) -> Result<ReadEnd, E> {
    let io = |source: std::io::Error| LogError::Io {
        path: path.to_owned(),
        source,
    };
    let mut magic = Vec::with_capacity(mcap::MAGIC.len());
    (&mut source)
        .take(mcap::MAGIC.len() as u64)
        .read_to_end(&mut magic)
        .map_err(io)?;
    if magic != mcap::MAGIC {
        return Err(LogError::NotMcap.into());
    }
    let mut source = std::io::Cursor::new(magic).chain(source);
    let mut end = ReadEnd::default();
    let mut topics_by_channel: HashMap<u16, String> = HashMap::new();
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(RECORD_LENGTH_LIMIT),
    );
    let mut clean_end = false;
    while let Some(event) = reader.next_event() {
        let (opcode, data) = match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let read = source.read(reader.insert(need)).map_err(io)?;
                reader.notify_read(read);
                continue;
            }
            Ok(LinearReadEvent::Record { opcode, data }) => (opcode, data),
            Err(error) => {
                end.damage = Some(describe(&error));
                break;
            }
        };
        let record = match mcap::parse_record(opcode, data) {
            Ok(record) => record,
            Err(error) => {
                end.damage = Some(describe(&error));
                break;
            }
        };
        match record {
            Record::Channel(channel) => {
                topics_by_channel.insert(channel.id, channel.topic);
            }
            Record::Message { header, data } => {
                let Some(topic) = topics_by_channel.get(&header.channel_id) else {
                    end.damage = Some(format!(
                        "message {} is on channel {}, which was never declared",
                        header.sequence, header.channel_id
                    ));
                    break;
                };
                let raw = RawMessage {
                    topic,
                    header: &header,
                    data: &data,
                };
                if let Flow::Stop(why) = visit(raw)? {
                    end.damage = Some(why);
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
    if !clean_end && end.damage.is_none() {
        end.damage = Some("the file ends before its data end record".to_owned());
    }
    Ok(end)
}

fn describe(error: &mcap::McapError) -> String {
    match error {
        mcap::McapError::UnexpectedEof => {
            "the file ends in the middle of a record (truncated)".to_owned()
        }
        other => other.to_string(),
    }
}

fn decode(topic: &str, data: &[u8]) -> Result<Option<LogMessage>, prost::DecodeError> {
    Ok(Some(match topic {
        topics::SPEC => LogMessage::Spec(v1::ExperimentSpecRecord::decode(data)?),
        topics::EVALUATIONS => LogMessage::Evaluation(v1::EvaluationRecord::decode(data)?),
        topics::POLICIES => LogMessage::Policy(v1::PolicyRecord::decode(data)?),
        topics::ITERATIONS => LogMessage::Iteration(v1::IterationMetrics::decode(data)?),
        topics::REFITS => LogMessage::Refit(v1::ManifoldRefit::decode(data)?),
        _ => return Ok(None),
    }))
}
