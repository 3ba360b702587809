//! Fuzzed readers: the sparse-model parsers (`cameras`, `images`, `points3D`, binary
//! and text) and the database's row decoding get arbitrary bytes and mutations of
//! valid files. Nothing may panic, every error must name the file (model) or the
//! table and row (database), and no allocation may be sized by a corrupt count.
//!
//! How "no unbounded allocation" is checked: this test binary installs a global
//! allocator that records, per thread, the largest single allocation requested. A
//! parser that trusted a count would ask for `count × record size` bytes at once; the
//! tests require every allocation made while parsing to stay below a small multiple
//! of the input's size (a parsed record may be larger in memory than on disk, and a
//! `Vec` may hold twice what it needs). SQLite's own allocations go through the C
//! allocator and are not counted; the decoding of what it returns is.
//!
//! Case counts: `TIEPOINT_FUZZ_CASES` (default 2000 per property; there are 10
//! properties plus exhaustive count overwrites). The whole binary runs in well under
//! a minute in release.
mod support;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use proptest::prelude::*;
use proptest::sample::Index;
use proptest::test_runner::{Config, TestRunner};
use rusqlite::types::Value;
use rusqlite::Connection;

use support::model::synthetic_model;
use tiepoint::colmap::camera_models::ALL_MODELS;
use tiepoint::colmap::database::{Database, DatabaseError};
use tiepoint::colmap::model::{binary, text, ModelError};
use tiepoint::colmap::Reconstruction;

// ------------------------------------------------------------ allocation tracking

struct LargestAllocation;

thread_local! {
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

fn note(size: usize) {
    // `try_with`: the slot may be gone while a thread is being torn down.
    let _ = LARGEST.try_with(|c| {
        if size > c.get() {
            c.set(size)
        }
    });
}

unsafe impl GlobalAlloc for LargestAllocation {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        System.alloc(layout)
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        System.alloc_zeroed(layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        System.realloc(ptr, layout, new_size)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
}

#[global_allocator]
static ALLOCATOR: LargestAllocation = LargestAllocation;

/// Runs `f` and returns its result with the largest single allocation it made.
fn largest_allocation_during<T>(f: impl FnOnce() -> T) -> (T, usize) {
    LARGEST.with(|c| c.set(0));
    let out = f();
    (out, LARGEST.with(|c| c.get()))
}

/// The most a parser may allocate at once for `input_len` bytes of input: a record in
/// memory is at most ~5× its smallest encoding (a text 2D point "1 2 -1" is 7 bytes,
/// 32 in memory), doubled for `Vec` growth, plus slack for error messages.
fn allocation_bound(input_len: usize) -> usize {
    16 * input_len + 64 * 1024
}

fn cases() -> u32 {
    std::env::var("TIEPOINT_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2000)
}

fn runner(cases: u32) -> TestRunner {
    TestRunner::new(Config {
        cases,
        failure_persistence: None,
        ..Config::default()
    })
}

// ------------------------------------------------------------------ the readers

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Reader {
    CamerasBin,
    ImagesBin,
    Points3dBin,
    CamerasTxt,
    ImagesTxt,
    Points3dTxt,
}

const READERS: [Reader; 6] = [
    Reader::CamerasBin,
    Reader::ImagesBin,
    Reader::Points3dBin,
    Reader::CamerasTxt,
    Reader::ImagesTxt,
    Reader::Points3dTxt,
];

impl Reader {
    fn file_name(self) -> &'static str {
        match self {
            Reader::CamerasBin => "cameras.bin",
            Reader::ImagesBin => "images.bin",
            Reader::Points3dBin => "points3D.bin",
            Reader::CamerasTxt => "cameras.txt",
            Reader::ImagesTxt => "images.txt",
            Reader::Points3dTxt => "points3D.txt",
        }
    }

    fn path(self) -> PathBuf {
        PathBuf::from("/fuzz/model").join(self.file_name())
    }

    /// The valid file of this kind for `rec`.
    fn encode(self, rec: &Reconstruction) -> Result<Vec<u8>, ModelError> {
        let p = self.path();
        Ok(match self {
            Reader::CamerasBin => binary::encode_cameras_bin(&p, &rec.cameras)?,
            Reader::ImagesBin => binary::encode_images_bin(&p, &rec.images)?,
            Reader::Points3dBin => binary::encode_points3d_bin(&rec.points3d),
            Reader::CamerasTxt => text::encode_cameras_txt(&p, &rec.cameras)?.into_bytes(),
            Reader::ImagesTxt => text::encode_images_txt(&p, &rec.images)?.into_bytes(),
            Reader::Points3dTxt => text::encode_points3d_txt(&rec.points3d).into_bytes(),
        })
    }

    /// Parses `data` and, on success, re-encodes what was parsed (the bytes a writer
    /// would produce from it).
    fn parse_and_encode(self, data: &[u8]) -> Result<Vec<u8>, ModelError> {
        let p = self.path();
        let mut rec = Reconstruction::default();
        // Text files reach the parser as `&str`; invalid UTF-8 is replaced, which
        // still exercises the parser on the rest.
        let text = String::from_utf8_lossy(data);
        match self {
            Reader::CamerasBin => rec.cameras = binary::parse_cameras_bin(&p, data)?,
            Reader::ImagesBin => rec.images = binary::parse_images_bin(&p, data)?,
            Reader::Points3dBin => rec.points3d = binary::parse_points3d_bin(&p, data)?,
            Reader::CamerasTxt => rec.cameras = text::parse_cameras_txt(&p, &text)?,
            Reader::ImagesTxt => rec.images = text::parse_images_txt(&p, &text)?,
            Reader::Points3dTxt => rec.points3d = text::parse_points3d_txt(&p, &text)?,
        }
        self.encode(&rec)
    }
}

/// Valid files of every kind, from two seeded models with all COLMAP 3.8 models.
fn valid_files(reader: Reader) -> Vec<Vec<u8>> {
    [(1u64, 3usize, 25usize), (7, 5, 12)]
        .iter()
        .map(|&(seed, images, points)| {
            let rec = synthetic_model(seed, &ALL_MODELS[..11], images, points, 0.3);
            reader.encode(&rec).expect("encoding a valid model")
        })
        .collect()
}

/// The property every input must satisfy: no panic (a panic fails the case), an
/// error names the file, allocation stays bounded, and a file that parses re-encodes
/// to bytes that parse to the same encoding (the reader and writer agree).
fn check_input(reader: Reader, data: &[u8]) -> Result<(), TestCaseError> {
    let (result, largest) = largest_allocation_during(|| reader.parse_and_encode(data));
    prop_assert!(
        largest <= allocation_bound(data.len()),
        "{}: a {}-byte input made a {largest}-byte allocation",
        reader.file_name(),
        data.len()
    );
    match result {
        Ok(encoded) => {
            let again = reader.parse_and_encode(&encoded);
            prop_assert!(
                again.as_ref().is_ok_and(|b| *b == encoded),
                "{}: parsed, but its re-encoding does not read back the same: {:?}",
                reader.file_name(),
                again.err()
            );
        }
        Err(e) => {
            let message = e.to_string();
            prop_assert!(
                message.contains(reader.file_name()),
                "error does not name the file: {message}"
            );
        }
    }
    Ok(())
}

// ------------------------------------------------------------------ mutations

#[derive(Debug, Clone)]
enum Mutation {
    FlipBit(Index, u8),
    SetByte(Index, u8),
    Truncate(Index),
    Insert(Index, Vec<u8>),
    Delete(Index, usize),
    /// Overwrites 8 bytes with a little-endian u64: where a count lives, a lie.
    OverwriteU64(Index, u64),
    /// Copies a chunk of the file to another place (records out of step).
    Splice(Index, Index, usize),
    /// Replaces a whitespace-separated token (text files) with an odd one.
    ReplaceToken(Index, &'static str),
}

const ODD_TOKENS: [&str; 14] = [
    "-1",
    "18446744073709551615",
    "18446744073709551616",
    "4294967296",
    "-9223372036854775809",
    "nan",
    "inf",
    "1e309",
    "",
    "#",
    "\n",
    "SIMPLE_PINHOLE",
    "THIN_PRISM_FISHEYE",
    "0x10",
];

fn huge_u64() -> impl Strategy<Value = u64> {
    prop_oneof![
        Just(u64::MAX),
        Just(u64::MAX - 1),
        Just(1u64 << 63),
        Just(1u64 << 40),
        Just(1u64 << 32),
        Just(u64::from(u32::MAX)),
        0u64..4096,
        any::<u64>(),
    ]
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<Index>(), 0u8..8).prop_map(|(i, b)| Mutation::FlipBit(i, b)),
        (any::<Index>(), any::<u8>()).prop_map(|(i, v)| Mutation::SetByte(i, v)),
        any::<Index>().prop_map(Mutation::Truncate),
        (any::<Index>(), prop::collection::vec(any::<u8>(), 1..16))
            .prop_map(|(i, b)| Mutation::Insert(i, b)),
        (any::<Index>(), 1usize..64).prop_map(|(i, n)| Mutation::Delete(i, n)),
        (any::<Index>(), huge_u64()).prop_map(|(i, v)| Mutation::OverwriteU64(i, v)),
        (any::<Index>(), any::<Index>(), 1usize..128)
            .prop_map(|(a, b, n)| Mutation::Splice(a, b, n)),
        (any::<Index>(), prop::sample::select(ODD_TOKENS.to_vec()))
            .prop_map(|(i, t)| Mutation::ReplaceToken(i, t)),
    ]
}

fn apply(data: &mut Vec<u8>, m: &Mutation) {
    let len = data.len();
    match m {
        Mutation::FlipBit(i, b) if len > 0 => data[i.index(len)] ^= 1 << b,
        Mutation::SetByte(i, v) if len > 0 => data[i.index(len)] = *v,
        Mutation::Truncate(i) => data.truncate(i.index(len + 1)),
        Mutation::Insert(i, bytes) => {
            let at = i.index(len + 1);
            data.splice(at..at, bytes.iter().copied());
        }
        Mutation::Delete(i, n) if len > 0 => {
            let at = i.index(len);
            data.drain(at..(at + n).min(len));
        }
        Mutation::OverwriteU64(i, v) if len >= 8 => {
            let at = i.index(len - 7);
            data[at..at + 8].copy_from_slice(&v.to_le_bytes());
        }
        Mutation::Splice(from, to, n) if len > 0 => {
            let a = from.index(len);
            let chunk: Vec<u8> = data[a..(a + n).min(len)].to_vec();
            let b = to.index(len + 1);
            data.splice(b..b, chunk);
        }
        Mutation::ReplaceToken(i, token) => {
            // Token boundaries of the (possibly already damaged) text.
            let mut starts = Vec::new();
            for (k, &c) in data.iter().enumerate() {
                let space = c.is_ascii_whitespace();
                let prev_space = k == 0 || data[k - 1].is_ascii_whitespace();
                if !space && prev_space {
                    starts.push(k);
                }
            }
            if starts.is_empty() {
                return;
            }
            let s = starts[i.index(starts.len())];
            let e = data[s..]
                .iter()
                .position(|c| c.is_ascii_whitespace())
                .map_or(len, |p| s + p);
            data.splice(s..e, token.bytes());
        }
        _ => {}
    }
}

fn fuzz_mutations(reader: Reader) {
    let files = valid_files(reader);
    let strategy = (0..files.len(), prop::collection::vec(mutation(), 1..6));
    runner(cases())
        .run(&strategy, |(which, mutations)| {
            let mut data = files[which].clone();
            for m in &mutations {
                apply(&mut data, m);
            }
            check_input(reader, &data)
        })
        .unwrap();
}

fn fuzz_arbitrary(reader: Reader) {
    // Raw bytes, and for text files lines of plausible tokens (which get much further
    // into the parser than raw bytes).
    let token = prop_oneof![
        prop::sample::select(ODD_TOKENS.to_vec()).prop_map(str::to_string),
        any::<i64>().prop_map(|v| v.to_string()),
        any::<u8>().prop_map(|v| v.to_string()),
        any::<f64>().prop_map(|v| v.to_string()),
        "[A-Z_]{1,20}",
        "[ -~]{0,8}",
    ];
    let line = prop::collection::vec(token, 0..14).prop_map(|t| t.join(" "));
    let text = prop::collection::vec(line, 0..10).prop_map(|l| l.join("\n").into_bytes());
    let bytes = prop::collection::vec(any::<u8>(), 0..600);
    let strategy = prop_oneof![bytes, text];
    runner(cases())
        .run(&strategy, |data| check_input(reader, &data))
        .unwrap();
}

#[test]
fn model_readers_survive_mutated_files() {
    for reader in READERS {
        fuzz_mutations(reader);
    }
}

#[test]
fn model_readers_survive_arbitrary_bytes() {
    for reader in READERS {
        fuzz_arbitrary(reader);
    }
}

#[test]
fn valid_files_parse_and_round_trip() {
    // The mutation tests start from these; they must be genuinely valid.
    for reader in READERS {
        for data in valid_files(reader) {
            let encoded = reader
                .parse_and_encode(&data)
                .unwrap_or_else(|e| panic!("{}: {e}", reader.file_name()));
            assert_eq!(encoded, data, "{}", reader.file_name());
        }
    }
}

// ------------------------------------------------------- counts at every offset

/// Offsets of every count field in a valid binary file, found by walking COLMAP's
/// layout independently of the reader (see the layout in `model::binary`).
fn count_offsets(reader: Reader, data: &[u8]) -> Vec<usize> {
    let u64_at = |o: usize| u64::from_le_bytes(data[o..o + 8].try_into().unwrap()) as usize;
    let mut offsets = vec![0];
    let n = u64_at(0);
    let mut o = 8;
    match reader {
        Reader::CamerasBin => {}
        Reader::ImagesBin => {
            for _ in 0..n {
                o += 4 + 32 + 24 + 4;
                o += data[o..].iter().position(|&b| b == 0).unwrap() + 1;
                offsets.push(o);
                o += 8 + 24 * u64_at(o);
            }
            assert_eq!(o, data.len());
        }
        Reader::Points3dBin => {
            for _ in 0..n {
                o += 8 + 24 + 3 + 8;
                offsets.push(o);
                o += 8 + 8 * u64_at(o);
            }
            assert_eq!(o, data.len());
        }
        _ => unreachable!("binary readers only"),
    }
    offsets
}

#[test]
fn huge_counts_fail_fast_without_allocating() {
    // Every count field of every binary file set to values no file could hold: the
    // reader must refuse quickly (an ImpossibleCount or Truncated error naming the
    // file), having allocated no more than the bound.
    let lies = [u64::MAX, 1 << 63, 1 << 40, 1 << 32, u64::from(u32::MAX)];
    for reader in [Reader::CamerasBin, Reader::ImagesBin, Reader::Points3dBin] {
        for data in valid_files(reader) {
            let offsets = count_offsets(reader, &data);
            assert!(offsets.len() > 1 || reader == Reader::CamerasBin);
            for &at in &offsets {
                for lie in lies {
                    let mut bad = data.clone();
                    bad[at..at + 8].copy_from_slice(&lie.to_le_bytes());
                    let start = Instant::now();
                    let (result, largest) =
                        largest_allocation_during(|| reader.parse_and_encode(&bad));
                    let took = start.elapsed();
                    let err = result.expect_err("a lying count must be refused");
                    assert!(
                        matches!(
                            err,
                            ModelError::ImpossibleCount { .. } | ModelError::Truncated { .. }
                        ),
                        "{} count at {at} = {lie}: {err}",
                        reader.file_name()
                    );
                    assert!(err.to_string().contains(reader.file_name()));
                    assert!(
                        largest <= allocation_bound(bad.len()),
                        "{} count at {at} = {lie}: allocated {largest} bytes",
                        reader.file_name()
                    );
                    assert!(took < Duration::from_secs(1), "{took:?}");
                }
            }
        }
    }
}

#[test]
fn any_u64_anywhere_is_handled() {
    // Exhaustive over offsets: a huge u64 written at every byte offset of every
    // binary file (it lands in counts, ids, doubles, names).
    for reader in [Reader::CamerasBin, Reader::ImagesBin, Reader::Points3dBin] {
        for data in valid_files(reader) {
            for at in 0..data.len() - 7 {
                for lie in [u64::MAX, 1 << 40] {
                    let mut bad = data.clone();
                    bad[at..at + 8].copy_from_slice(&lie.to_le_bytes());
                    let mut runner = runner(1);
                    runner
                        .run(&Just(()), |_| check_input(reader, &bad))
                        .unwrap_or_else(|e| panic!("offset {at}, value {lie}: {e}"));
                }
            }
        }
    }
}

// ------------------------------------------------------------ database blobs

/// A temporary COLMAP database read through tiepoint, with a second raw connection
/// that writes arbitrary rows into it (no foreign keys, no type checks beyond the
/// schema's).
struct FuzzDb {
    _dir: tempfile::TempDir,
    path: PathBuf,
    db: Database,
    raw: Connection,
}

impl FuzzDb {
    fn new() -> Self {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("fuzz.db");
        let db = Database::create(&path).unwrap();
        let raw = Connection::open(&path).unwrap();
        raw.execute_batch("PRAGMA synchronous=OFF; PRAGMA foreign_keys=OFF")
            .unwrap();
        Self {
            _dir: dir,
            path,
            db,
            raw,
        }
    }

    /// Replaces the content of `table` with one row; `None` when SQLite itself
    /// refuses the row (a NOT NULL or CHECK constraint), which is not a reader case.
    fn put(&self, table: &str, columns: &[&str], values: Vec<Value>) -> Option<()> {
        self.raw
            .execute(&format!("DELETE FROM {table}"), [])
            .unwrap();
        let marks: Vec<String> = (1..=values.len()).map(|i| format!("?{i}")).collect();
        let sql = format!(
            "INSERT INTO {table} ({}) VALUES ({})",
            columns.join(", "),
            marks.join(", ")
        );
        self.raw
            .execute(&sql, rusqlite::params_from_iter(values))
            .ok()
            .map(|_| ())
    }
}

/// Values of any SQLite type, biased towards the sizes that matter for blobs.
fn sql_value(blob_len: usize) -> impl Strategy<Value = Value> {
    prop_oneof![
        1 => Just(Value::Null),
        3 => prop_oneof![
            Just(i64::MAX),
            Just(i64::MIN),
            Just(-1i64),
            Just(1i64 << 31),
            Just(1i64 << 62),
            0i64..10,
            any::<i64>(),
        ]
        .prop_map(Value::Integer),
        1 => any::<f64>().prop_map(Value::Real),
        1 => "[ -~]{0,12}".prop_map(Value::Text),
        4 => prop::collection::vec(any::<u8>(), 0..blob_len).prop_map(Value::Blob),
    ]
}

/// A blob that is usually a plausible size for `elem`-byte elements.
fn shaped_blob(elem: usize) -> impl Strategy<Value = (i64, i64, Value)> {
    prop_oneof![
        // Consistent rows × cols × elem, then possibly off by one.
        (0i64..40, 0i64..8, -1i64..=1).prop_flat_map(move |(r, c, skew)| {
            let len = ((r * c) as usize * elem).saturating_add_signed(skew as isize);
            prop::collection::vec(any::<u8>(), len..=len).prop_map(move |b| (r, c, Value::Blob(b)))
        }),
        (sql_value(64), sql_value(64), sql_value(512)).prop_map(|(r, c, d)| {
            let int = |v: &Value| match v {
                Value::Integer(i) => *i,
                _ => 2,
            };
            (int(&r), int(&c), d)
        }),
    ]
}

fn db_runner() -> TestRunner {
    runner(cases())
}

fn assert_corrupt_names(err: &DatabaseError, table: &str, key: &str, path: &Path) {
    let message = err.to_string();
    assert!(
        matches!(err, DatabaseError::Corrupt { table: t, .. } if *t == table),
        "{table}: not a Corrupt error: {message}"
    );
    assert!(
        message.contains(key),
        "{table}: does not name {key}: {message}"
    );
    assert!(
        message.contains(&path.display().to_string()),
        "{table}: does not name the file: {message}"
    );
}

fn blob_len(v: &Value) -> usize {
    match v {
        Value::Blob(b) => b.len(),
        Value::Text(t) => t.len(),
        _ => 0,
    }
}

#[test]
fn keypoint_and_descriptor_rows_with_arbitrary_shapes() {
    let f = FuzzDb::new();
    let strategy = (1u32..5, shaped_blob(4), shaped_blob(1), any::<bool>());
    db_runner()
        .run(
            &strategy,
            |(image_id, (kr, kc, kd), (dr, dc, dd), use_keypoints)| {
                let (table, elem, rows, cols, data) = if use_keypoints {
                    ("keypoints", 4, kr, kc, kd)
                } else {
                    ("descriptors", 1, dr, dc, dd)
                };
                let len = blob_len(&data);
                let is_blob = matches!(data, Value::Blob(_) | Value::Null);
                let values = vec![
                    Value::Integer(i64::from(image_id)),
                    Value::Integer(rows),
                    Value::Integer(cols),
                    data,
                ];
                if f.put(table, &["image_id", "rows", "cols", "data"], values)
                    .is_none()
                {
                    return Ok(());
                }
                let (result, largest) = largest_allocation_during(|| {
                    if use_keypoints {
                        f.db.keypoints(image_id)
                            .map(|k| k.map(|k| (k.rows(), k.cols(), k.data().len() * 4)))
                    } else {
                        f.db.descriptors(image_id)
                            .map(|d| d.map(|d| (d.rows(), d.cols(), d.data().len())))
                    }
                });
                prop_assert!(
                    largest <= allocation_bound(len),
                    "{table}: {largest} bytes allocated"
                );
                match result {
                    Ok(Some((r, c, bytes))) => {
                        // Accepted only when the shape is exactly what the blob holds
                        // (an empty row may come back with a default column count).
                        prop_assert!(is_blob, "{table}: a non-blob value was accepted");
                        prop_assert_eq!(bytes, len);
                        if len > 0 {
                            prop_assert_eq!((r as i64, c as i64), (rows, cols));
                            prop_assert_eq!(r * c * elem, len);
                        } else {
                            prop_assert_eq!(r, 0);
                        }
                        if use_keypoints && r > 0 {
                            prop_assert!([2, 4, 6].contains(&c), "keypoints with {c} columns");
                        }
                    }
                    Ok(None) => prop_assert!(false, "{table}: the row was not found"),
                    Err(e) => {
                        assert_corrupt_names(&e, table, &format!("image_id {image_id}"), &f.path)
                    }
                }
                Ok(())
            },
        )
        .unwrap();
}

#[test]
fn match_and_geometry_rows_with_arbitrary_blobs() {
    let f = FuzzDb::new();
    let fixed = |n: usize| {
        prop_oneof![
            3 => Just(Value::Null),
            3 => prop::collection::vec(any::<u8>(), 8 * n..=8 * n).prop_map(Value::Blob),
            1 => Just(Value::Blob(Vec::new())),
            2 => sql_value(100),
        ]
    };
    let pair_id = prop_oneof![
        (1u32..6, 1u32..6)
            .prop_map(|(a, b)| 2147483647i64 * i64::from(a.min(b)) + i64::from(a.max(b))),
        any::<i64>(),
        Just(-1i64),
        Just(i64::MAX),
    ];
    let strategy = (
        pair_id,
        shaped_blob(8),
        prop_oneof![(-1i64..8), any::<i64>()].prop_map(Value::Integer),
        [fixed(9), fixed(9), fixed(9), fixed(4), fixed(3)],
        any::<bool>(),
    );
    db_runner()
        .run(
            &strategy,
            |(pair_id, (rows, cols, data), config, mats, geometry)| {
                let len = blob_len(&data);
                let mut values = vec![
                    Value::Integer(pair_id),
                    Value::Integer(rows),
                    Value::Integer(cols),
                    data,
                ];
                let ok = if geometry {
                    values.push(config);
                    values.extend(mats);
                    f.put(
                        "two_view_geometries",
                        &[
                            "pair_id", "rows", "cols", "data", "config", "F", "E", "H", "qvec",
                            "tvec",
                        ],
                        values,
                    )
                } else {
                    f.put("matches", &["pair_id", "rows", "cols", "data"], values)
                };
                if ok.is_none() {
                    return Ok(());
                }
                let table = if geometry {
                    "two_view_geometries"
                } else {
                    "matches"
                };
                let (result, largest) = largest_allocation_during(|| {
                    if geometry {
                        f.db.all_two_view_geometries().map(|v| {
                            v.into_iter()
                                .map(|(p, g)| (p, g.inlier_matches))
                                .collect::<Vec<_>>()
                        })
                    } else {
                        f.db.all_matches()
                    }
                });
                prop_assert!(
                    largest <= allocation_bound(len + 200),
                    "{table}: {largest} bytes"
                );
                match result {
                    Ok(rows_read) => {
                        prop_assert_eq!(rows_read.len(), 1);
                        let ((a, b), m) = &rows_read[0];
                        prop_assert!(pair_id >= 0);
                        // A pair id beyond any two valid image ids (both below 2^31 − 1)
                        // is read with the impossible id u32::MAX (documented clamp), so
                        // it can never be taken for a real pair.
                        let round_trips =
                            2147483647u64 * u64::from(*a) + u64::from(*b) == pair_id as u64;
                        prop_assert!(
                            round_trips || *a == u32::MAX || *b == u32::MAX,
                            "pair id {} read as ({}, {})",
                            pair_id,
                            a,
                            b
                        );
                        if !round_trips {
                            return Ok(());
                        }
                        prop_assert_eq!(m.len() * 8, len);
                        if len > 0 {
                            prop_assert_eq!((rows, cols), (m.len() as i64, 2));
                        }
                        // A pair asked for by its ids reads the same row, oriented.
                        if *a < *b {
                            if geometry {
                                let g = f.db.two_view_geometry(*b, *a);
                                prop_assert!(g.is_ok(), "{:?}", g.err());
                            } else {
                                let swapped = f.db.matches(*b, *a).map_err(|e| e.to_string());
                                let want: Vec<[u32; 2]> = m.iter().map(|x| [x[1], x[0]]).collect();
                                prop_assert_eq!(swapped, Ok(Some(want)));
                            }
                        }
                    }
                    Err(e) => assert_corrupt_names(&e, table, "pair_id", &f.path),
                }
                Ok(())
            },
        )
        .unwrap();
}

#[test]
fn camera_and_image_rows_with_arbitrary_values() {
    let f = FuzzDb::new();
    let camera = (
        prop_oneof![1i64..4, any::<i64>()],
        prop_oneof![0i64..20, any::<i64>()],
        sql_value(16),
        sql_value(16),
        prop_oneof![
            (0usize..17)
                .prop_flat_map(|n| prop::collection::vec(any::<u8>(), 8 * n..=8 * n))
                .prop_map(Value::Blob),
            sql_value(200),
        ],
        sql_value(8),
    );
    let image = (
        prop_oneof![1i64..4, any::<i64>()],
        prop_oneof![
            "[ -~]{1,30}".prop_map(Value::Text),
            prop::collection::vec(any::<u8>(), 0..40).prop_map(Value::Blob),
            sql_value(20),
        ],
        prop_oneof![1i64..4, any::<i64>()],
    );
    db_runner()
        .run(
            &(camera, image),
            |((id, model, w, h, params, prior), (image_id, name, cam))| {
                let len = blob_len(&params);
                if f.put(
                    "cameras",
                    &[
                        "camera_id",
                        "model",
                        "width",
                        "height",
                        "params",
                        "prior_focal_length",
                    ],
                    vec![
                        Value::Integer(id),
                        Value::Integer(model),
                        w,
                        h,
                        params,
                        prior,
                    ],
                )
                .is_some()
                {
                    let (result, largest) = largest_allocation_during(|| f.db.cameras());
                    prop_assert!(largest <= allocation_bound(len), "cameras: {largest} bytes");
                    match result {
                        Ok(cams) => {
                            prop_assert_eq!(cams.len(), 1);
                            let c = &cams[0];
                            prop_assert_eq!(i64::from(c.camera_id), id);
                            prop_assert_eq!(c.params.len(), c.model.num_params());
                            prop_assert_eq!(c.params.len() * 8, len);
                            prop_assert_eq!(i64::from(c.model.id()), model);
                        }
                        Err(e) => {
                            let message = e.to_string();
                            prop_assert!(message.contains("cameras"), "{}", message);
                            prop_assert!(message.contains(&f.path.display().to_string()));
                        }
                    }
                }
                if f.put(
                    "images",
                    &["image_id", "name", "camera_id"],
                    vec![Value::Integer(image_id), name.clone(), Value::Integer(cam)],
                )
                .is_some()
                {
                    match f.db.images() {
                        Ok(images) => {
                            prop_assert_eq!(images.len(), 1);
                            prop_assert_eq!(i64::from(images[0].image_id), image_id);
                            prop_assert_eq!(i64::from(images[0].camera_id), cam);
                            if let Value::Text(t) = &name {
                                prop_assert_eq!(&images[0].name, t);
                            }
                        }
                        Err(e) => {
                            let message = e.to_string();
                            prop_assert!(message.contains("images"), "{}", message);
                            prop_assert!(message.contains(&f.path.display().to_string()));
                        }
                    }
                }
                Ok(())
            },
        )
        .unwrap();
}

#[test]
fn corrupt_row_among_good_ones_is_named() {
    // A realistic corruption: one keypoint row among many is cut short. The reader
    // of that image names it; the others still read.
    let f = FuzzDb::new();
    f.raw.execute("DELETE FROM keypoints", []).unwrap();
    for id in 1..=20i64 {
        let n = 10 + id;
        let mut blob = vec![0u8; (n * 2 * 4) as usize];
        if id == 13 {
            blob.truncate(blob.len() - 3);
        }
        f.raw
            .execute(
                "INSERT INTO keypoints (image_id, rows, cols, data) VALUES (?1, ?2, 2, ?3)",
                rusqlite::params![id, n, blob],
            )
            .unwrap();
    }
    let mut by_id = BTreeMap::new();
    for id in 1..=20u32 {
        by_id.insert(id, f.db.keypoints(id));
    }
    for (id, r) in by_id {
        if id == 13 {
            let err = r.expect_err("the cut row must be refused");
            assert_corrupt_names(&err, "keypoints", "image_id 13", &f.path);
        } else {
            let k = r.unwrap().unwrap();
            assert_eq!(k.rows(), 10 + id as usize);
        }
    }
}

#[test]
fn allocation_tracker_sees_a_large_allocation() {
    // The bound above is only a check if the tracker works: a 10 MiB buffer must
    // register, and a parse of a small valid file must stay far below it.
    let (v, largest) = largest_allocation_during(|| vec![1u8; 10 << 20]);
    assert_eq!(v.len(), 10 << 20);
    assert!(largest >= 10 << 20, "tracker saw only {largest} bytes");
    let data = &valid_files(Reader::ImagesBin)[0];
    let (r, largest) = largest_allocation_during(|| Reader::ImagesBin.parse_and_encode(data));
    assert!(r.is_ok());
    assert!(largest <= allocation_bound(data.len()));
}
