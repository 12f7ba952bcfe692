//! Lengths a recording claims never become allocations: files made to claim gigabytes
//! are read to the point where they lie, with the reason, and the largest single
//! allocation the reader made is measured by this binary's allocator.
// The measuring allocator is the only unsafe code: a `GlobalAlloc` cannot be written
// without it.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::collections::BTreeMap;
use std::io::Cursor;
use std::sync::atomic::{AtomicUsize, Ordering};

use boresight_record::read::{MAGIC, RECORD_LIMIT};
use boresight_record::{Recorder, Source, read_bytes};
use boresight_schemas::{Attitude, Message, VehicleId};

/// The system allocator, remembering the largest block ever asked of it.
struct Largest;

static LARGEST: AtomicUsize = AtomicUsize::new(0);

// SAFETY: every call is forwarded unchanged to `System`; only a size is recorded.
unsafe impl GlobalAlloc for Largest {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        LARGEST.fetch_max(layout.size(), Ordering::Relaxed);
        // SAFETY: the caller's contract is passed on.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: the caller's contract is passed on.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LARGEST.fetch_max(new_size, Ordering::Relaxed);
        // SAFETY: the caller's contract is passed on.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: Largest = Largest;

/// No allocation of the reader may exceed a few reads of the file: no length is believed
/// before its bytes are there, and these files are small. (A real record may still be up
/// to `RECORD_LIMIT`.)
const ALLOWED: usize = 1 << 20;
const _: () = assert!(ALLOWED < RECORD_LIMIT);

fn record(opcode: u8, body: &[u8]) -> Vec<u8> {
    let mut out = vec![opcode];
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(body);
    out
}

fn string(s: &str) -> Vec<u8> {
    let mut out = (s.len() as u32).to_le_bytes().to_vec();
    out.extend_from_slice(s.as_bytes());
    out
}

/// A recording of `n` attitude samples of uav-1, flushed (chunks closed) but not finished:
/// what a running recorder has on disk.
fn good_start(n: u64) -> (Vec<u8>, Vec<Message>) {
    let vehicle = VehicleId::new("uav-1").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("running.mcap");
    let mut recorder = Recorder::create(&path, BTreeMap::new()).unwrap();
    let mut messages = Vec::new();
    for k in 0..n {
        let m = Message::Attitude(Attitude {
            vehicle: vehicle.clone(),
            stamp_ns: 1_780_000_000_000_000_000 + k * 10_000_000,
            yaw_rad: 0.25,
            pitch_rad: 0.0,
            roll_rad: 0.0,
        });
        recorder.message(&m, Source::Log, m.stamp_ns()).unwrap();
        messages.push(m);
    }
    recorder.flush().unwrap();
    // What a recorder still running has on disk.
    let bytes = std::fs::read(&path).unwrap();
    (bytes, messages)
}

/// Reads `bytes`, which must stop at a lie that `reason` names, after `before` messages.
fn refused(bytes: &[u8], before: usize, reason: &str) {
    let got = read_bytes(bytes).unwrap();
    let why = got.cut_short.as_deref().unwrap_or_default();
    assert!(why.contains(reason), "expected {reason:?}, got {why:?}");
    assert_eq!(got.messages.len(), before, "{why}");
    assert!(!got.finished);
    let largest = LARGEST.load(Ordering::Relaxed);
    assert!(largest <= ALLOWED, "an allocation of {largest} bytes");
}

#[test]
fn the_fuzzers_33_byte_file_claiming_4_gib_is_read_without_allocating_it() {
    // Found by tests/fuzz's mcap_reader: a header whose profile string claims 4.29 GB
    // (the fuzz target prepends the magic). Before, the mcap crate allocated it.
    let found = include_bytes!(
        "../../../tests/fuzz/regressions/mcap_reader/oom-473d267507473a78cfe235a6db03bddcbf569552"
    );
    let bytes = [MAGIC, &found[..]].concat();
    let got = read_bytes(&bytes).unwrap();
    assert!(got.messages.is_empty() && !got.finished);
    assert!(got.cut_short.is_some());
    let largest = LARGEST.load(Ordering::Relaxed);
    assert!(largest <= ALLOWED, "an allocation of {largest} bytes");
}

#[test]
fn a_schema_name_longer_than_its_record_is_refused_by_name() {
    let (mut bytes, messages) = good_start(30);
    let mut body = 7u16.to_le_bytes().to_vec();
    body.extend_from_slice(&0xffff_fff0u32.to_le_bytes());
    body.extend_from_slice(b"boresight.Message");
    bytes.extend(record(0x03, &body));
    refused(&bytes, messages.len(), "name runs past its end");
}

#[test]
fn a_channel_metadata_string_longer_than_its_map_is_refused() {
    let (mut bytes, messages) = good_start(10);
    let mut body = 9u16.to_le_bytes().to_vec();
    body.extend_from_slice(&1u16.to_le_bytes());
    body.extend(string("/uav-1/message/attitude"));
    body.extend(string("json"));
    // A map of 12 bytes whose key claims 2 GB.
    body.extend_from_slice(&12u32.to_le_bytes());
    body.extend_from_slice(&0x8000_0000u32.to_le_bytes());
    body.extend_from_slice(b"vehicle\0");
    bytes.extend(record(0x04, &body));
    refused(&bytes, messages.len(), "metadata runs past its end");
}

#[test]
fn a_chunk_claiming_a_terabyte_uncompressed_is_refused_before_it_is_decompressed() {
    // With a CRC the whole chunk is checked before any record of it is used, so its size
    // is checked first; without one (CRC 0, allowed by the format) it is decompressed as
    // it is read, one record at a time, each record under the limit.
    for (crc, reason) in [(0x5eed_0001u32, "exceeds limit"), (0, "compression stream")] {
        let (mut bytes, messages) = good_start(20);
        let compressed = [0u8; 64];
        let mut body = Vec::new();
        body.extend_from_slice(&0u64.to_le_bytes()); // message start time
        body.extend_from_slice(&1u64.to_le_bytes()); // message end time
        body.extend_from_slice(&(1u64 << 40).to_le_bytes()); // uncompressed size
        body.extend_from_slice(&crc.to_le_bytes()); // uncompressed CRC
        body.extend(string("lz4"));
        body.extend_from_slice(&(compressed.len() as u64).to_le_bytes());
        body.extend_from_slice(&compressed);
        bytes.extend(record(0x06, &body));
        refused(&bytes, messages.len(), reason);
    }
}

#[test]
fn a_record_longer_than_the_limit_is_refused_before_it_is_buffered() {
    let (mut bytes, messages) = good_start(5);
    // A message record whose length claims 1 TB, followed by a few real bytes.
    bytes.push(0x05);
    bytes.extend_from_slice(&(1u64 << 40).to_le_bytes());
    bytes.extend_from_slice(&[0u8; 100]);
    refused(&bytes, messages.len(), "exceeds limit");
}

#[test]
fn a_finished_file_still_reads_whole_after_the_checks() {
    let vehicle = VehicleId::new("uav-1").unwrap();
    let mut recorder = Recorder::new(Cursor::new(Vec::new()), BTreeMap::new()).unwrap();
    for k in 0..500u64 {
        let m = Message::Attitude(Attitude {
            vehicle: vehicle.clone(),
            stamp_ns: 1_780_000_000_000_000_000 + k * 10_000_000,
            yaw_rad: 0.001 * k as f64,
            pitch_rad: 0.0,
            roll_rad: 0.0,
        });
        recorder.message(&m, Source::Log, m.stamp_ns()).unwrap();
    }
    let (_, sink) = recorder.finish().unwrap();
    let got = read_bytes(&sink.into_inner()).unwrap();
    assert!(got.finished, "{:?}", got.cut_short);
    assert_eq!(got.cut_short, None);
    assert_eq!(got.messages.len(), 500);
}
