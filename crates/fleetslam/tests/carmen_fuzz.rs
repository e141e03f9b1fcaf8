//! Fuzzing the CARMEN reader with proptest: whatever the bytes, `parse_carmen` returns
//! Ok or Err and never panics, hangs or allocates without bound.
//!
//! Inputs per run (printed by each test): 10,000 arbitrary byte strings, 4,000 token
//! soups of CARMEN-like words, 12,000 valid logs with random mutations, and 2,000
//! unmutated valid logs checked value by value: 28,000 in all.
#![allow(clippy::unwrap_used)] // a panic is how a test fails

use fleetslam::io::carmen::{parse_carmen, CarmenLog, ParseError};
use proptest::prelude::*;
use proptest::sample::Index;
use proptest::test_runner::{Config, TestRunner};
use std::cell::Cell;

fn runner(cases: u32) -> TestRunner {
    // No regression files: a failure prints its shrunk input instead.
    TestRunner::new(Config { cases, failure_persistence: None, ..Config::default() })
}

/// Whatever a successful parse returns must be self-consistent.
fn check_invariants(log: &CarmenLog) -> Result<(), TestCaseError> {
    prop_assert!(!log.scans.is_empty());
    for s in &log.scans {
        prop_assert!(s.stamp_secs.is_finite());
        prop_assert!((1..=4).contains(&s.laser_id));
        prop_assert!(s.line >= 1 && s.line <= log.line_count);
        prop_assert!(s.angle_min_rad.is_finite() && s.angle_increment_rad.is_finite());
        prop_assert!(s.max_range_m > 0.0 && s.max_range_m.is_finite());
        prop_assert!(s.ranges_m.iter().all(|r| r.is_finite()));
    }
    for o in &log.odometry {
        prop_assert!(o.line <= log.line_count && o.stamp_secs.is_finite());
    }
    // Interpolation must not panic either, with or without ODOM records.
    let scans = log.scans_of(1);
    if let Ok(poses) = log.scan_odometry(&scans) {
        prop_assert_eq!(poses.len(), scans.len());
    }
    Ok(())
}

fn parse_bytes(bytes: &[u8]) -> Result<(), TestCaseError> {
    match parse_carmen(bytes, "fuzz.clf") {
        Ok(log) => check_invariants(&log),
        Err(e) => {
            // Every error renders, and names the source.
            let shown = e.to_string();
            prop_assert!(shown.starts_with("fuzz.clf"), "{}", shown);
            if let ParseError::Field { line, .. } = e {
                prop_assert!(line >= 1);
            }
            Ok(())
        }
    }
}

#[test]
fn carmen_fuzz_arbitrary_bytes() {
    let runs = Cell::new(0usize);
    runner(10_000)
        .run(&prop::collection::vec(any::<u8>(), 0..4096), |bytes| {
            runs.set(runs.get() + 1);
            parse_bytes(&bytes)
        })
        .unwrap();
    eprintln!("carmen fuzz: {} arbitrary byte strings parsed without panicking", runs.get());
    assert!(runs.get() >= 10_000);
}

/// Words that steer the parser into its message paths and edge cases.
const WORDS: &[&str] = &[
    "FLASER",
    "RLASER",
    "ODOM",
    "ROBOTLASER1",
    "ROBOTLASER2",
    "RAWLASER1",
    "RAWLASER4",
    "PARAM",
    "ROBOTSEEN",
    "TRUEPOS",
    "#",
    "0",
    "1",
    "2",
    "3",
    "180",
    "-1",
    "1.5",
    "nan",
    "inf",
    "-inf",
    "1e400",
    "99999",
    "100000",
    "100001",
    "18446744073709551616",
    "nohost",
    "robot_front_laser_max",
    "robot_frontlaser_offset",
    "robot_rearlaser_offset",
    "\u{ff}",
    "\n",
    "\r\n",
    " ",
    "\t",
    "",
    "0x10",
    "+",
    "-",
    ".",
    "e",
    "1e-400",
];

#[test]
fn carmen_fuzz_token_soup() {
    let runs = Cell::new(0usize);
    let word = prop::sample::select(WORDS);
    let soup = prop::collection::vec((word, prop::bool::ANY), 0..300);
    runner(4_000)
        .run(&soup, |words| {
            runs.set(runs.get() + 1);
            let mut text = String::new();
            for (w, newline) in words {
                text.push_str(w);
                text.push(if newline { '\n' } else { ' ' });
            }
            parse_bytes(text.as_bytes())
        })
        .unwrap();
    eprintln!("carmen fuzz: {} token soups parsed without panicking", runs.get());
    assert!(runs.get() >= 4_000);
}

/// One valid log line, with the values that the checking test compares.
#[derive(Clone, Debug)]
enum Line {
    Odom { x: f64, t: f64 },
    Flaser { rear: bool, ranges: Vec<f32>, t: f64 },
    RobotLaser { id: u8, ranges: Vec<f32>, remissions: usize, t: f64 },
    RawLaser { id: u8, ranges: Vec<f32>, t: f64 },
    Param,
    Seen,
    Comment,
    Unknown,
}

fn num() -> impl Strategy<Value = f64> {
    (-1.0e4..1.0e4f64).prop_map(|v| (v * 1000.0).round() / 1000.0)
}

fn ranges(max_len: usize) -> impl Strategy<Value = Vec<f32>> {
    let len = prop_oneof![0..max_len, Just(180usize), Just(181), Just(360), Just(361)];
    len.prop_flat_map(|n| prop::collection::vec((0u32..8200).prop_map(|cm| cm as f32 / 100.0), n))
}

fn line() -> impl Strategy<Value = Line> {
    prop_oneof![
        (num(), num()).prop_map(|(x, t)| Line::Odom { x, t }),
        (any::<bool>(), ranges(40), num()).prop_map(|(rear, ranges, t)| Line::Flaser { rear, ranges, t }),
        (1u8..=4, ranges(40), 0usize..5, num()).prop_map(|(id, ranges, remissions, t)| Line::RobotLaser {
            id,
            ranges,
            remissions,
            t
        }),
        (1u8..=4, ranges(40), num()).prop_map(|(id, ranges, t)| Line::RawLaser { id, ranges, t }),
        Just(Line::Param),
        Just(Line::Seen),
        Just(Line::Comment),
        Just(Line::Unknown),
    ]
}

fn join(values: &[f32]) -> String {
    values.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(" ")
}

fn render(line: &Line) -> String {
    match line {
        Line::Odom { x, t } => format!("ODOM {x} -2.5 0.75 0.1 0.0 0 {t} nohost {t}"),
        Line::Flaser { rear, ranges, t } => format!(
            "{} {} {} 1.0 2.0 {} 1.0 2.0 0.5 {t} host {t}",
            if *rear { "RLASER" } else { "FLASER" },
            ranges.len(),
            join(ranges),
            if *rear { 0.5 + std::f64::consts::PI } else { 0.5 }
        ),
        Line::RobotLaser { id, ranges, remissions, t } => format!(
            "ROBOTLASER{id} 0 -1.570796 3.141593 0.017453 81.9 0.01 0 {} {} {remissions} {} \
             0.22 0 0 0 0 0 0 0 0 0 0 {t} nohost {t}",
            ranges.len(),
            join(ranges),
            vec!["7"; *remissions].join(" ")
        ),
        Line::RawLaser { id, ranges, t } => {
            format!("RAWLASER{id} 0 -1.570796 3.141593 0.017453 81.9 0.01 0 {} {} 0 {t} nohost {t}", ranges.len(), join(ranges))
        }
        Line::Param => "PARAM robot_front_laser_max 50.0 nohost 0".to_string(),
        Line::Seen => "ROBOTSEEN b 1.0 2.0 0.3 5.0 nohost 5.0".to_string(),
        Line::Comment => "# a comment 1 2 3".to_string(),
        Line::Unknown => "TRUEPOS 1 2 3 4 5 6 7 nohost 8".to_string(),
    }
}

fn log_lines() -> impl Strategy<Value = Vec<Line>> {
    prop::collection::vec(line(), 1..8)
}

fn render_log(lines: &[Line]) -> Vec<u8> {
    lines.iter().map(|l| render(l) + "\n").collect::<String>().into_bytes()
}

#[test]
fn carmen_fuzz_valid_logs_parse_exactly() {
    let runs = Cell::new(0usize);
    runner(2_000)
        .run(&log_lines(), |lines| {
            runs.set(runs.get() + 1);
            let bytes = render_log(&lines);
            let scans: Vec<&Line> = lines
                .iter()
                .filter(|l| matches!(l, Line::Flaser { .. } | Line::RobotLaser { .. } | Line::RawLaser { .. }))
                .collect();
            let parsed = parse_carmen(bytes.as_slice(), "valid.clf");
            if scans.is_empty() {
                let empty = matches!(parsed, Err(ParseError::Empty { .. }));
                prop_assert!(empty, "expected Empty, got {:?}", parsed);
                return Ok(());
            }
            let log = parsed.map_err(|e| TestCaseError::fail(e.to_string()))?;
            check_invariants(&log)?;
            prop_assert_eq!(log.line_count, lines.len());
            prop_assert_eq!(log.scans.len(), scans.len());
            for (scan, line) in log.scans.iter().zip(&scans) {
                let (id, ranges, t) = match line {
                    Line::Flaser { rear, ranges, t } => (if *rear { 2 } else { 1 }, ranges, t),
                    Line::RobotLaser { id, ranges, t, .. } | Line::RawLaser { id, ranges, t } => (*id, ranges, t),
                    _ => unreachable!(),
                };
                prop_assert_eq!(scan.laser_id, id);
                prop_assert_eq!(&scan.ranges_m, ranges);
                prop_assert_eq!(scan.stamp_secs, *t);
            }
            let odoms: Vec<f64> =
                lines.iter().filter_map(|l| if let Line::Odom { x, .. } = l { Some(*x) } else { None }).collect();
            prop_assert_eq!(log.odometry.iter().map(|o| o.pose.x).collect::<Vec<_>>(), odoms);
            let unknown = lines.iter().filter(|l| matches!(l, Line::Unknown)).count();
            prop_assert_eq!(log.skipped.get("TRUEPOS").copied().unwrap_or(0), unknown);
            Ok(())
        })
        .unwrap();
    eprintln!("carmen fuzz: {} valid logs parsed exactly", runs.get());
}

/// One edit to a valid log's bytes.
#[derive(Clone, Debug)]
enum Mutation {
    Truncate(Index),
    ReplaceToken(Index, &'static str),
    FlipByte(Index, u8),
    DuplicateToken(Index),
    RemoveToken(Index),
    InsertBytes(Index, Vec<u8>),
    DuplicateLine(Index),
}

const GARBAGE: &[&str] = &[
    "",
    "x",
    "nan",
    "NaN",
    "inf",
    "-inf",
    "infinity",
    "1e400",
    "1e39",
    "-1",
    "-0",
    "0",
    "1.5",
    "99999999999999999999",
    "100001",
    "99999",
    "4294967296",
    "-9223372036854775809",
    "0x1f",
    "1_0",
    "+",
    "-",
    ".",
    "e5",
    "FLASER",
    "ODOM",
    "#",
    "\n",
    "\r",
    "\u{0}",
    "\u{fffd}",
    "1.2.3",
    "12:00",
];

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        any::<Index>().prop_map(Mutation::Truncate),
        (any::<Index>(), prop::sample::select(GARBAGE)).prop_map(|(i, g)| Mutation::ReplaceToken(i, g)),
        (any::<Index>(), 1u8..=255).prop_map(|(i, x)| Mutation::FlipByte(i, x)),
        any::<Index>().prop_map(Mutation::DuplicateToken),
        any::<Index>().prop_map(Mutation::RemoveToken),
        (any::<Index>(), prop::collection::vec(any::<u8>(), 1..6)).prop_map(|(i, b)| Mutation::InsertBytes(i, b)),
        any::<Index>().prop_map(Mutation::DuplicateLine),
    ]
}

/// Byte ranges of the whitespace-separated tokens.
fn token_spans(bytes: &[u8]) -> Vec<(usize, usize)> {
    let mut spans = Vec::new();
    let mut start = None;
    for (i, b) in bytes.iter().enumerate() {
        match (b.is_ascii_whitespace(), start) {
            (false, None) => start = Some(i),
            (true, Some(s)) => {
                spans.push((s, i));
                start = None;
            }
            _ => {}
        }
    }
    if let Some(s) = start {
        spans.push((s, bytes.len()));
    }
    spans
}

fn apply(bytes: &mut Vec<u8>, m: &Mutation) {
    let spans = token_spans(bytes);
    let token = |i: &Index| (!spans.is_empty()).then(|| spans[i.index(spans.len())]);
    match m {
        Mutation::Truncate(i) => bytes.truncate(i.index(bytes.len() + 1)),
        Mutation::ReplaceToken(i, g) => {
            if let Some((s, e)) = token(i) {
                bytes.splice(s..e, g.bytes());
            }
        }
        Mutation::FlipByte(i, x) => {
            if !bytes.is_empty() {
                let at = i.index(bytes.len());
                bytes[at] ^= x;
            }
        }
        Mutation::DuplicateToken(i) => {
            if let Some((s, e)) = token(i) {
                let mut copy = bytes[s..e].to_vec();
                copy.push(b' ');
                bytes.splice(s..s, copy);
            }
        }
        Mutation::RemoveToken(i) => {
            if let Some((s, e)) = token(i) {
                bytes.drain(s..e);
            }
        }
        Mutation::InsertBytes(i, b) => {
            let at = i.index(bytes.len() + 1);
            bytes.splice(at..at, b.iter().copied());
        }
        Mutation::DuplicateLine(i) => {
            let starts: Vec<usize> = std::iter::once(0)
                .chain(bytes.iter().enumerate().filter(|(_, &b)| b == b'\n').map(|(k, _)| k + 1))
                .filter(|&k| k < bytes.len())
                .collect();
            if !starts.is_empty() {
                let s = starts[i.index(starts.len())];
                let e = bytes[s..].iter().position(|&b| b == b'\n').map_or(bytes.len(), |p| s + p + 1);
                let copy = bytes[s..e].to_vec();
                bytes.splice(s..s, copy);
            }
        }
    }
}

#[test]
fn carmen_fuzz_mutated_valid_logs() {
    let runs = Cell::new(0usize);
    let errors = Cell::new(0usize);
    let cases = (log_lines(), prop::collection::vec(mutation(), 1..5));
    runner(12_000)
        .run(&cases, |(lines, mutations)| {
            runs.set(runs.get() + 1);
            let mut bytes = render_log(&lines);
            for m in &mutations {
                apply(&mut bytes, m);
            }
            if parse_carmen(bytes.as_slice(), "fuzz.clf").is_err() {
                errors.set(errors.get() + 1);
            }
            parse_bytes(&bytes)
        })
        .unwrap();
    eprintln!(
        "carmen fuzz: {} mutated valid logs parsed without panicking ({} rejected with an error)",
        runs.get(),
        errors.get()
    );
    assert!(runs.get() >= 12_000);
}
