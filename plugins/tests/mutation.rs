//! Mutation test: valid PCD (ascii, binary, binary_compressed), PLY and XYZ bytes with
//! bytes flipped, inserted, deleted, truncated and header numbers replaced must parse
//! to `Ok` (a consistent cloud) or a clean `Err`: never a panic, and never more memory
//! than a bound proportional to the input (checked by a counting allocator).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: a failure is the report

use flow_core::cloud::{Column, ColumnData, PointCloud};
use flow_plugins::io::{self, PcdData, pcd, ply, xyz};
use proptest::prelude::*;
use proptest::sample::Index;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

/// Counts this thread's live heap bytes and their peak.
struct Counting;

thread_local! {
    static LIVE: Cell<usize> = const { Cell::new(0) };
    static PEAK: Cell<usize> = const { Cell::new(0) };
}

fn track(add: usize, sub: usize) {
    let _ = LIVE.try_with(|l| {
        let v = l.get().saturating_add(add).saturating_sub(sub);
        l.set(v);
        let _ = PEAK.try_with(|p| p.set(p.get().max(v)));
    });
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        track(l.size(), 0);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        track(0, l.size());
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        track(l.size(), 0);
        unsafe { System.alloc_zeroed(l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, new: usize) -> *mut u8 {
        track(new, l.size());
        unsafe { System.realloc(p, l, new) }
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

/// Peak bytes allocated above the current level while running `f`.
fn peak_of<T>(f: impl FnOnce() -> T) -> (T, usize) {
    let base = LIVE.with(Cell::get);
    PEAK.with(|p| p.set(base));
    let out = f();
    (out, PEAK.with(Cell::get) - base)
}

fn cloud() -> PointCloud {
    let n = 12;
    let mut c = PointCloud::from_points(
        (0..n)
            .map(|i| {
                let f = i as f32;
                if i % 5 == 0 {
                    [f32::NAN; 3]
                } else {
                    [f * 0.5, -f, f * f * 1e-3]
                }
            })
            .collect(),
    );
    c.width = 4;
    c.height = 3;
    c.intensity = Some((0..n).map(|i| i as f32).collect());
    c.rgb = Some(
        (0..n as u32)
            .map(|i| 0xff00_0000 | (i * 0x010203))
            .collect(),
    );
    c.extra.push(Column {
        name: "ring".into(),
        count: 1,
        data: ColumnData::U16((0..n as u16).collect()),
    });
    c.extra.push(Column {
        name: "hist".into(),
        count: 2,
        data: ColumnData::I8((0..2 * n as i8).collect()),
    });
    c
}

fn seeds() -> Vec<Vec<u8>> {
    let c = cloud();
    vec![
        pcd::encode_pcd(&c, PcdData::Ascii),
        pcd::encode_pcd(&c, PcdData::Binary),
        pcd::encode_pcd(&c, PcdData::BinaryCompressed),
        ply::encode_ply(&c, false),
        ply::encode_ply(&c, true),
        xyz::encode_xyz(&c, ' ').into_bytes(),
        xyz::encode_xyz(&c, ',').into_bytes(),
    ]
}

#[derive(Debug, Clone)]
enum Op {
    Flip(Index, u8),
    Insert(Index, u8),
    Delete(Index),
    Truncate(Index),
    /// Replace the i-th run of digits in the first 600 bytes by this number.
    Number(Index, u64),
    /// Overwrite 4 bytes with a little-endian u32 (sizes of compressed data).
    Word(Index, u32),
}

fn op() -> impl Strategy<Value = Op> {
    let num = prop_oneof![
        Just(0u64),
        Just(1),
        Just(3),
        Just(255),
        Just(65_536),
        Just(u32::MAX as u64),
        Just(u64::MAX),
        Just(4_000_000_000_000),
        any::<u64>(),
        0u64..100,
    ];
    prop_oneof![
        3 => (any::<Index>(), 1u8..=255).prop_map(|(i, x)| Op::Flip(i, x)),
        1 => (any::<Index>(), any::<u8>()).prop_map(|(i, x)| Op::Insert(i, x)),
        1 => any::<Index>().prop_map(Op::Delete),
        1 => any::<Index>().prop_map(Op::Truncate),
        3 => (any::<Index>(), num).prop_map(|(i, x)| Op::Number(i, x)),
        1 => (any::<Index>(), any::<u32>()).prop_map(|(i, x)| Op::Word(i, x)),
    ]
}

fn apply(bytes: &mut Vec<u8>, op: &Op) {
    if bytes.is_empty() {
        return;
    }
    match op {
        Op::Flip(i, x) => {
            let i = i.index(bytes.len());
            bytes[i] ^= x;
        }
        Op::Insert(i, x) => bytes.insert(i.index(bytes.len() + 1), *x),
        Op::Delete(i) => {
            bytes.remove(i.index(bytes.len()));
        }
        Op::Truncate(i) => bytes.truncate(i.index(bytes.len())),
        Op::Number(i, x) => {
            let head = &bytes[..bytes.len().min(600)];
            let mut runs = Vec::new();
            let mut k = 0;
            while k < head.len() {
                if head[k].is_ascii_digit() {
                    let s = k;
                    while k < head.len() && head[k].is_ascii_digit() {
                        k += 1;
                    }
                    runs.push((s, k));
                }
                k += 1;
            }
            if !runs.is_empty() {
                let (s, e) = runs[i.index(runs.len())];
                bytes.splice(s..e, x.to_string().into_bytes());
            }
        }
        Op::Word(i, x) => {
            if bytes.len() >= 4 {
                let i = i.index(bytes.len() - 3);
                bytes[i..i + 4].copy_from_slice(&x.to_le_bytes());
            }
        }
    }
}

/// Allowed peak: LZF expands at most 88×, and a decoded point takes at most a few
/// times its stored bytes; plus a constant for small structures.
fn bound(len: usize) -> usize {
    400 * len + (1 << 16)
}

fn check(bytes: &[u8]) -> Result<(), TestCaseError> {
    let (result, peak) = peak_of(|| io::parse_cloud(bytes, "mutant"));
    prop_assert!(
        peak <= bound(bytes.len()),
        "peak {peak} bytes for {} input bytes",
        bytes.len()
    );
    if let Ok(c) = result {
        prop_assert!(c.check_consistent().is_ok());
    }
    Ok(())
}

#[test]
fn seeds_are_valid() {
    for s in seeds() {
        let c = io::parse_cloud(&s, "seed").unwrap();
        assert_eq!(c.len(), 12);
    }
}

/// Cases per run: `PROPTEST_CASES` for a longer run, else `default`.
fn cases(default: u32) -> u32 {
    std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(20_000), failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn mutated_files_never_panic_or_overallocate(
        which in 0usize..7,
        ops in proptest::collection::vec(op(), 1..4),
    ) {
        let mut bytes = seeds().swap_remove(which);
        for op in &ops {
            apply(&mut bytes, op);
        }
        check(&bytes)?;
    }
}

#[test]
fn lying_headers_do_not_allocate_what_they_claim() {
    let c = cloud();
    for data in [PcdData::Ascii, PcdData::Binary, PcdData::BinaryCompressed] {
        let text = pcd::encode_pcd(&c, data);
        let s = String::from_utf8_lossy(&text).into_owned();
        let lied = s.replacen("WIDTH 4", "WIDTH 400000000", 1).replacen(
            "POINTS 12",
            "POINTS 1200000000",
            1,
        );
        let mut bytes = lied.into_bytes();
        bytes.truncate(bytes.len().min(text.len() + 20));
        let (r, peak) = peak_of(|| pcd::parse_pcd(&bytes, "liar"));
        assert!(r.is_err(), "{data}");
        assert!(peak <= bound(bytes.len()), "{data}: peak {peak}");
    }
    let p = b"ply\nformat binary_little_endian 1.0\nelement vertex 4000000000\nproperty double x\nproperty double y\nproperty double z\nend_header\n\0\0\0\0";
    let (r, peak) = peak_of(|| ply::parse_ply(p, "liar.ply"));
    assert!(r.is_err() && peak <= bound(p.len()));
}
