//! What the master's integration tests share: byte-level mutations of a file, scratch
//! folders, and decoding an MCAP file with nothing but its own registered schemas.
// Each test binary uses the part it needs.
#![allow(dead_code)]

use std::path::PathBuf;

use proptest::prelude::*;

/// A fresh scratch folder `poms-TEST-PID-NAME` in the temp dir.
pub fn scratch(test: &str, name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("poms-{test}-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

/// One change to a file's bytes.
#[derive(Debug, Clone)]
pub enum ByteMutation {
    Flip {
        at: usize,
        bits: u8,
    },
    Set {
        at: usize,
        value: u8,
    },
    Truncate {
        at: usize,
    },
    Insert {
        at: usize,
        bytes: Vec<u8>,
    },
    Remove {
        at: usize,
        len: usize,
    },
    /// Eight bytes overwritten by a length-like value (u64::MAX, u32::MAX, any).
    Length {
        at: usize,
        value: u64,
    },
}

/// Mutations weighted towards small changes, which keep most of a file parseable.
pub fn byte_mutation() -> impl Strategy<Value = ByteMutation> {
    prop_oneof![
        3 => (any::<usize>(), 1..=255u8).prop_map(|(at, bits)| ByteMutation::Flip { at, bits }),
        2 => (any::<usize>(), any::<u8>()).prop_map(|(at, value)| ByteMutation::Set { at, value }),
        1 => any::<usize>().prop_map(|at| ByteMutation::Truncate { at }),
        1 => (any::<usize>(), proptest::collection::vec(any::<u8>(), 1..16))
            .prop_map(|(at, bytes)| ByteMutation::Insert { at, bytes }),
        1 => (any::<usize>(), 1..64usize).prop_map(|(at, len)| ByteMutation::Remove { at, len }),
        1 => (any::<usize>(), prop_oneof![Just(u64::MAX), Just(u64::from(u32::MAX)), any::<u64>()])
            .prop_map(|(at, value)| ByteMutation::Length { at, value }),
    ]
}

/// Applies `mutation` to `bytes` (positions taken modulo the length).
pub fn apply(bytes: &mut Vec<u8>, mutation: &ByteMutation) {
    let n = bytes.len().max(1);
    match mutation {
        ByteMutation::Flip { at, bits } => {
            if let Some(b) = bytes.get_mut(at % n) {
                *b ^= bits;
            }
        }
        ByteMutation::Set { at, value } => {
            if let Some(b) = bytes.get_mut(at % n) {
                *b = *value;
            }
        }
        ByteMutation::Truncate { at } => bytes.truncate(at % n),
        ByteMutation::Insert { at, bytes: more } => {
            let at = at % (bytes.len() + 1);
            bytes.splice(at..at, more.iter().copied());
        }
        ByteMutation::Remove { at, len } => {
            let at = at % n;
            let end = (at + len).min(bytes.len());
            if at < end {
                bytes.drain(at..end);
            }
        }
        ByteMutation::Length { at, value } => {
            if bytes.is_empty() {
                return;
            }
            let at = at % n;
            let end = (at + 8).min(bytes.len());
            let le = value.to_le_bytes();
            bytes[at..end].copy_from_slice(&le[..end - at]);
        }
    }
}

/// One message of an MCAP file, decoded generically.
pub struct Decoded {
    pub topic: String,
    pub schema: String,
    pub sequence: u32,
    pub log_time: u64,
    pub message: prost_reflect::DynamicMessage,
}

/// Decodes every message of the MCAP `bytes` with the file's own schemas only (protobuf
/// FileDescriptorSets), as an independent reader would.
pub fn decode_with_own_schemas(bytes: &[u8]) -> Vec<Decoded> {
    use prost_reflect::{DescriptorPool, DynamicMessage};
    let mut pools: std::collections::HashMap<u16, DescriptorPool> = Default::default();
    let mut out = Vec::new();
    for message in mcap::MessageStream::new(bytes).expect("an MCAP file") {
        let message = message.expect("a readable message");
        assert_eq!(message.channel.message_encoding, "protobuf");
        let schema = message
            .channel
            .schema
            .as_ref()
            .expect("every channel has a schema");
        assert_eq!(schema.encoding, "protobuf");
        let pool = pools.entry(schema.id).or_insert_with(|| {
            DescriptorPool::decode(schema.data.as_ref())
                .expect("the schema is a complete FileDescriptorSet")
        });
        let descriptor = pool
            .get_message_by_name(&schema.name)
            .unwrap_or_else(|| panic!("the schema's set defines {}", schema.name));
        let decoded = DynamicMessage::decode(descriptor, message.data.as_ref())
            .unwrap_or_else(|e| panic!("a {} message decodes: {e}", schema.name));
        out.push(Decoded {
            topic: message.channel.topic.clone(),
            schema: schema.name.clone(),
            sequence: message.sequence,
            log_time: message.log_time,
            message: decoded,
        });
    }
    out
}
