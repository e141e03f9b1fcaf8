//! Reader for CARMEN laser logs (`.clf` / `.log`, plain or gzip-compressed).
//!
//! Understood messages: `ODOM`, `FLASER`, `RLASER`, `ROBOTLASER1..4`, `RAWLASER1..4`,
//! `PARAM` and `ROBOTSEEN`. Every other message type is skipped and counted in
//! [`CarmenLog::skipped`]; `#` comments and blank lines are ignored.
//!
//! The reader is strict about the messages it understands: a line with a missing,
//! extra, non-numeric or non-finite field is an error naming the file, the 1-based
//! line and the field, rather than a scan silently shifted by one token. It never
//! panics, whatever the bytes (see the fuzz tests in `tests/carmen_fuzz.rs`).
//!
//! Beam geometry of the old `FLASER`/`RLASER` format, which carries no angles: beam 0
//! is at `-pi/2` in the laser frame and the increment follows CARMEN's own reader
//! (`carmen_laser_guess_angle_increment` in `readlog.c`): a SICK LMS gives 181 beams at
//! 1° or 361 at 0.5° over a full 180°, and the 180- and 360-beam forms are those scans
//! with the last beam dropped, so they keep the 1° / 0.5° step (spanning 179° /
//! 179.5°). The naive `pi/(n-1)` would give 1.0056° / 0.5014° for them, which no SICK
//! produces and which skews the far edge of the scan by up to 1°. Other counts use
//! `pi/(n-1)`, i.e. a full 180° span.

use crate::geometry::{normalize_angle, Pose2};
use flate2::read::MultiGzDecoder;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::f64::consts::PI;
use std::fmt::Write as _;
use std::fs::File;
use std::io::{self, BufRead, BufReader, Read};
use std::num::IntErrorKind;
use std::path::Path;

/// `max_range_m` of FLASER/RLASER scans when the log has no `robot_*_laser_max` PARAM.
/// SICK logs mark "no return" with a reading just under 82 m: 81.91 in fr079 and MIT
/// CSAIL, but 81.83 in Intel, so the cut sits below both (81.9 would turn Intel's
/// 68k no-return readings into walls at 81.83 m). No SICK return lies in between.
pub const FLASER_DEFAULT_MAX_RANGE_M: f64 = 81.8;

/// Largest reading or remission count accepted; real 2D lasers give a few thousand.
/// Checked before anything is allocated, so a corrupt count cannot exhaust memory.
pub const MAX_READINGS: usize = 100_000;

/// Longest line accepted; a real laser line is a few kilobytes, and even
/// [`MAX_READINGS`] ranges and remissions fit in a few megabytes.
pub const MAX_LINE_BYTES: usize = 8 << 20;

/// One laser scan, whatever message it came from.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LaserScan {
    /// The message's `ipc_timestamp`.
    pub stamp_secs: f64,
    /// 1-based line number in the file.
    pub line: usize,
    /// 1 = front (FLASER, ROBOTLASER1, RAWLASER1), 2 = rear (RLASER, ROBOTLASER2,
    /// RAWLASER2), 3/4 for the third and fourth lasers.
    pub laser_id: u8,
    /// Angle of beam 0 in the laser frame.
    pub angle_min_rad: f64,
    pub angle_increment_rad: f64,
    /// Readings `>=` this are "no return".
    pub max_range_m: f64,
    pub ranges_m: Vec<f32>,
    /// The laser's mount pose in the robot frame.
    pub robot_from_laser: Pose2,
    /// The robot's odometry pose (world_from_robot, odometry frame) carried by the
    /// message, if it has one (RAWLASER messages do not).
    pub odom: Option<Pose2>,
}

impl LaserScan {
    /// Angle of beam `i` in the laser frame.
    pub fn beam_angle_rad(&self, i: usize) -> f64 {
        self.angle_min_rad + self.angle_increment_rad * i as f64
    }
}

/// An `ODOM` message: world_from_robot in the odometry frame.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct OdomRecord {
    pub stamp_secs: f64,
    pub line: usize,
    pub pose: Pose2,
}

/// A `ROBOTSEEN` message: another robot's centre seen in the observer's robot frame.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RobotSeen {
    pub stamp_secs: f64,
    pub line: usize,
    pub observed: String,
    pub observed_in_observer: Pose2,
}

/// A parsed log.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CarmenLog {
    /// The path as given, for messages.
    pub source: String,
    /// All laser scans in file order.
    pub scans: Vec<LaserScan>,
    pub odometry: Vec<OdomRecord>,
    pub detections: Vec<RobotSeen>,
    pub params: BTreeMap<String, String>,
    /// Message type -> number of lines skipped because the type is not understood.
    pub skipped: BTreeMap<String, usize>,
    /// Lines in the file, comments and blank lines included.
    pub line_count: usize,
}

#[derive(Debug, thiserror::Error)]
pub enum ParseError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: io::Error,
    },
    #[error("{path}:{line}: {message_type} field '{field}': {message}")]
    Field { path: String, line: usize, message_type: String, field: String, message: String },
    #[error("{path}: {message}")]
    Empty { path: String, message: String },
    /// Records given as arrays (see [`CarmenLog::from_arrays`]) that cannot be used.
    #[error("{path}: {message}")]
    Invalid { path: String, message: String },
}

impl ParseError {
    /// The 1-based line the error is on, where it is about one line.
    pub fn line(&self) -> Option<usize> {
        match self {
            ParseError::Field { line, .. } => Some(*line),
            _ => None,
        }
    }
}

/// Reads a CARMEN log from a file, plain or gzip (detected by its magic bytes, so a
/// compressed file need not be named `.gz`).
///
/// # Errors
/// [`ParseError::Io`] if the file cannot be opened or read (or is corrupt gzip),
/// [`ParseError::Field`] for a malformed line, [`ParseError::Empty`] if it holds no scan.
pub fn read_carmen(path: &Path) -> Result<CarmenLog, ParseError> {
    let source = path.display().to_string();
    let io_err = |e: io::Error| ParseError::Io { path: source.clone(), source: e };
    let mut file = File::open(path).map_err(io_err)?;

    // Peek at two bytes without seeking, so any `Read` would do.
    let mut magic = [0u8; 2];
    let mut got = 0;
    while got < magic.len() {
        match file.read(&mut magic[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(io_err(e)),
        }
    }
    let head = io::Cursor::new(magic[..got].to_vec());
    let stream = head.chain(file);
    if magic[..got] == [0x1f, 0x8b] {
        parse_carmen(BufReader::with_capacity(1 << 16, MultiGzDecoder::new(stream)), &source)
    } else {
        parse_carmen(BufReader::with_capacity(1 << 16, stream), &source)
    }
}

/// Parses a CARMEN log from any buffered reader; `source` names it in messages.
///
/// # Errors
/// As [`read_carmen`]; the first malformed line ends the parse.
pub fn parse_carmen<R: BufRead>(reader: R, source: &str) -> Result<CarmenLog, ParseError> {
    parse_lines(reader, source, 1, true)
}

/// Parses a piece of a CARMEN log: `text` holds whole lines, the first of which is
/// line `first_line` of `source` (so messages and `line` fields name the real line).
/// Unlike [`parse_carmen`], a piece without scans is no error (a networked node
/// receives a log record by record); PARAMs apply to the piece's scans only.
///
/// # Errors
/// [`ParseError::Field`] for a malformed line.
pub fn parse_carmen_piece(text: &str, source: &str, first_line: usize) -> Result<CarmenLog, ParseError> {
    parse_lines(io::Cursor::new(text.as_bytes()), source, first_line, false)
}

fn parse_lines<R: BufRead>(mut reader: R, source: &str, first_line: usize, need_scans: bool) -> Result<CarmenLog, ParseError> {
    let mut parser = LogParser {
        log: CarmenLog { source: source.to_string(), line_count: first_line.saturating_sub(1), ..CarmenLog::default() },
        fixups: Vec::new(),
        param_lines: BTreeMap::new(),
        tokens_capacity: 16,
    };
    let mut buf: Vec<u8> = Vec::with_capacity(8192);
    loop {
        buf.clear();
        // `take` caps the bytes one line may pull in: a newline-free stream cannot
        // grow the buffer without bound.
        let read = (&mut reader).take(MAX_LINE_BYTES as u64 + 1).read_until(b'\n', &mut buf).map_err(|e| ParseError::Io {
            path: source.to_string(),
            source: io::Error::new(e.kind(), format!("reading line {}: {e}", parser.log.line_count + 1)),
        })?;
        if read == 0 {
            break;
        }
        parser.log.line_count += 1;
        if buf.len() > MAX_LINE_BYTES {
            return Err(ParseError::Field {
                path: source.to_string(),
                line: parser.log.line_count,
                message_type: lossy_token(first_token(&buf)),
                field: "line".to_string(),
                message: format!("line longer than {MAX_LINE_BYTES} bytes"),
            });
        }
        parser.line(&buf)?;
    }
    parser.finish(need_scans)
}

/// How a scan that carries no odometry pose of its own (RAWLASER lines, every scan
/// of a ROS bag) gets one: `[input] scan_odometry`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ScanOdometry {
    /// The odometry records linearly interpolated at the scan's stamp (the default).
    #[default]
    Interpolate,
    /// The last odometry record before the scan in the input's record order (`line`:
    /// a log's lines, a bag's messages as written), held, not interpolated: what a
    /// CARMEN logger attaches to each laser line, so what a bag made from such a log
    /// needs to give the log's odometry back.
    Latest,
}

impl CarmenLog {
    /// Scans of one laser (default pipelines use laser_id 1) in file order.
    pub fn scans_of(&self, laser_id: u8) -> Vec<&LaserScan> {
        self.scans.iter().filter(|s| s.laser_id == laser_id).collect()
    }

    /// The odometry pose at each of the given scans: the message's own odometry if it
    /// has one, else the `ODOM` records linearly interpolated at the scan's
    /// `stamp_secs` (angle on the shortest arc), clamped to the first/last record.
    ///
    /// # Errors
    /// [`ParseError::Empty`], naming the file and the scan's line, if a scan has no
    /// odometry of its own and the log has no `ODOM` records.
    pub fn scan_odometry(&self, scans: &[&LaserScan]) -> Result<Vec<Pose2>, ParseError> {
        self.scan_odometry_by(scans, ScanOdometry::Interpolate)
    }

    /// As [`CarmenLog::scan_odometry`], with the odometry of scans that carry none
    /// taken as `how` says: interpolated at the scan's stamp, or the last record
    /// before the scan's `line` (the first record for scans before any).
    ///
    /// # Errors
    /// As [`CarmenLog::scan_odometry`].
    pub fn scan_odometry_by(&self, scans: &[&LaserScan], how: ScanOdometry) -> Result<Vec<Pose2>, ParseError> {
        // Stamps are not guaranteed monotonic in file order (several hosts log);
        // interpolate over a time-sorted view, or hold over a line-sorted one.
        let mut sorted: Vec<&OdomRecord> = Vec::new();
        if scans.iter().any(|s| s.odom.is_none()) {
            sorted = self.odometry.iter().collect();
            match how {
                ScanOdometry::Interpolate => sorted.sort_by(|a, b| a.stamp_secs.total_cmp(&b.stamp_secs)),
                ScanOdometry::Latest => sorted.sort_by_key(|r| r.line),
            }
        }
        let odometry_of = |scan: &LaserScan| match how {
            ScanOdometry::Interpolate => interpolate_odometry(&sorted, scan.stamp_secs),
            ScanOdometry::Latest => {
                let before = sorted.partition_point(|r| r.line < scan.line);
                sorted.get(before.saturating_sub(1)).map(|r| r.pose)
            }
        };
        scans
            .iter()
            .map(|scan| match scan.odom {
                Some(pose) => Ok(pose),
                None => odometry_of(scan).ok_or_else(|| ParseError::Empty {
                    path: self.source.clone(),
                    message: format!(
                        "the scan at line {} (laser {}, t = {} s) has no odometry: its \
                             message carries no robot pose and the file has no ODOM records \
                             to take it from",
                        scan.line, scan.laser_id, scan.stamp_secs
                    ),
                }),
            })
            .collect()
    }
}

/// Linear interpolation in a time-sorted slice, clamped at both ends; None if empty.
fn interpolate_odometry(by_time: &[&OdomRecord], stamp_secs: f64) -> Option<Pose2> {
    let first = by_time.first()?;
    let after = by_time.partition_point(|r| r.stamp_secs <= stamp_secs);
    if after == 0 {
        return Some(first.pose);
    }
    let a = by_time[after - 1];
    let Some(b) = by_time.get(after) else {
        return Some(a.pose);
    };
    // a.stamp <= t < b.stamp, so dt > 0.
    let dt = b.stamp_secs - a.stamp_secs;
    let w = ((stamp_secs - a.stamp_secs) / dt).clamp(0.0, 1.0);
    Some(Pose2::new(
        a.pose.x + w * (b.pose.x - a.pose.x),
        a.pose.y + w * (b.pose.y - a.pose.y),
        a.pose.theta + w * normalize_angle(b.pose.theta - a.pose.theta),
    ))
}

/// Fields of a scan that depend on PARAMs, resolved when the whole file is read
/// (PARAMs describe the hardware; a late one still applies to every scan).
enum Fixup {
    /// FLASER/RLASER: max range from `robot_front_laser_max` / `robot_rear_laser_max`.
    FlaserMaxRange { scan: usize, rear: bool },
    /// RAWLASER: mount pose from `robot_frontlaser_offset` / `robot_rearlaser_offset`.
    RawMount { scan: usize, laser_id: u8 },
}

struct LogParser {
    log: CarmenLog,
    fixups: Vec<Fixup>,
    /// Line of the last definition of each PARAM, for messages about bad values.
    param_lines: BTreeMap<String, usize>,
    /// Tokens of the longest line so far, to size the next line's token vector once.
    tokens_capacity: usize,
}

/// The field names after the readings of FLASER / RLASER.
const FLASER_TRAILER: [&str; 9] =
    ["x", "y", "theta", "odom_x", "odom_y", "odom_theta", "ipc_timestamp", "ipc_hostname", "logger_timestamp"];

/// ROBOTLASER's fields after the remissions.
const ROBOTLASER_TRAILER_LEN: usize = 14;
/// RAWLASER's fields after the remissions.
const RAWLASER_TRAILER_LEN: usize = 3;

impl LogParser {
    fn line(&mut self, bytes: &[u8]) -> Result<(), ParseError> {
        let message_type_bytes = first_token(bytes);
        if message_type_bytes.is_empty() || message_type_bytes[0] == b'#' {
            return Ok(());
        }
        let line = self.log.line_count;
        let Ok(message_type) = std::str::from_utf8(message_type_bytes) else {
            return Err(self.utf8_error(bytes, line));
        };
        if !is_understood(message_type) {
            // Counted without validating the rest, so odd bytes in a message nobody
            // reads cannot fail the file.
            match self.log.skipped.get_mut(message_type) {
                Some(count) => *count += 1,
                None => {
                    self.log.skipped.insert(message_type.to_string(), 1);
                }
            }
            return Ok(());
        }
        let Ok(text) = std::str::from_utf8(bytes) else {
            return Err(self.utf8_error(bytes, line));
        };
        let mut tokens: Vec<&str> = Vec::with_capacity(self.tokens_capacity);
        tokens.extend(text.split_ascii_whitespace());
        // Capped so that one freak line does not make every later line allocate big.
        self.tokens_capacity = self.tokens_capacity.max(tokens.len().min(4096));
        let mut fields = Fields { source: &self.log.source, line, message_type, tokens: &tokens, pos: 1, counted: false };
        match message_type {
            "ODOM" => {
                let odom = parse_odom(&mut fields)?;
                self.log.odometry.push(odom);
            }
            "FLASER" | "RLASER" => {
                let rear = message_type == "RLASER";
                let scan = parse_flaser(&mut fields, if rear { 2 } else { 1 })?;
                self.fixups.push(Fixup::FlaserMaxRange { scan: self.log.scans.len(), rear });
                self.log.scans.push(scan);
            }
            "PARAM" => {
                let name = fields.next("name")?;
                let value = fields.next("value")?;
                // Trailing host/timestamp fields are optional and unused.
                self.param_lines.insert(name.to_string(), line);
                self.log.params.insert(name.to_string(), value.to_string());
            }
            "ROBOTSEEN" => {
                let seen = parse_robotseen(&mut fields)?;
                self.log.detections.push(seen);
            }
            _ => {
                if let Some(laser_id) = numbered(message_type, "ROBOTLASER") {
                    let scan = parse_robotlaser(&mut fields, laser_id)?;
                    self.log.scans.push(scan);
                } else if let Some(laser_id) = numbered(message_type, "RAWLASER") {
                    let scan = parse_rawlaser(&mut fields, laser_id)?;
                    self.fixups.push(Fixup::RawMount { scan: self.log.scans.len(), laser_id });
                    self.log.scans.push(scan);
                }
            }
        }
        Ok(())
    }

    fn utf8_error(&self, bytes: &[u8], line: usize) -> ParseError {
        let (offset, field_index) = match std::str::from_utf8(bytes) {
            Ok(_) => (0, 0),
            Err(e) => {
                let at = e.valid_up_to();
                let before = bytes.get(..at).unwrap_or(bytes);
                let index = before.split(|b| b.is_ascii_whitespace()).filter(|t| !t.is_empty()).count();
                // `index` counts tokens started before the bad byte; if the bad byte
                // continues a token, that token is number index-1.
                let continues = before.last().is_some_and(|b| !b.is_ascii_whitespace());
                (at, if continues { index.saturating_sub(1) } else { index })
            }
        };
        ParseError::Field {
            path: self.log.source.clone(),
            line,
            message_type: lossy_token(first_token(bytes)),
            field: "text".to_string(),
            message: format!("invalid UTF-8 at byte {} of the line (in whitespace-separated field {field_index})", offset + 1),
        }
    }

    fn finish(mut self, need_scans: bool) -> Result<CarmenLog, ParseError> {
        if need_scans && self.log.scans.is_empty() {
            let source = &self.log.source;
            let message = if self.log.line_count == 0 {
                format!("empty file: no laser scans in {source}")
            } else {
                let mut m = format!(
                    "no laser scans in {source} ({} lines, {} ODOM, {} PARAM",
                    self.log.line_count,
                    self.log.odometry.len(),
                    self.log.params.len()
                );
                // A few types say enough; garbage can hold thousands.
                for (name, count) in self.log.skipped.iter().take(8) {
                    let _ = write!(m, ", {count} {} skipped", quote(name));
                }
                if self.log.skipped.len() > 8 {
                    let _ = write!(m, ", {} more types skipped", self.log.skipped.len() - 8);
                }
                m.push(')');
                m
            };
            return Err(ParseError::Empty { path: self.log.source.clone(), message });
        }
        // A PARAM is parsed only if some scan uses it: a log may carry odd values for
        // parameters nobody here reads.
        let (mut front_flaser, mut rear_flaser, mut front_raw, mut rear_raw) = (false, false, false, false);
        for fixup in &self.fixups {
            match fixup {
                Fixup::FlaserMaxRange { rear: false, .. } => front_flaser = true,
                Fixup::FlaserMaxRange { rear: true, .. } => rear_flaser = true,
                Fixup::RawMount { laser_id: 1, .. } => front_raw = true,
                Fixup::RawMount { laser_id: 2, .. } => rear_raw = true,
                Fixup::RawMount { .. } => {}
            }
        }
        let front_max = self.param_f64_if(front_flaser, "robot_front_laser_max", true)?;
        let rear_max = self.param_f64_if(rear_flaser, "robot_rear_laser_max", true)?;
        let front_offset = self.param_f64_if(front_raw, "robot_frontlaser_offset", false)?;
        let rear_offset = self.param_f64_if(rear_raw, "robot_rearlaser_offset", false)?;
        for fixup in std::mem::take(&mut self.fixups) {
            match fixup {
                Fixup::FlaserMaxRange { scan, rear } => {
                    if let Some(s) = self.log.scans.get_mut(scan) {
                        let param = if rear { rear_max } else { front_max };
                        s.max_range_m = param.unwrap_or(FLASER_DEFAULT_MAX_RANGE_M);
                    }
                }
                Fixup::RawMount { scan, laser_id } => {
                    if let Some(s) = self.log.scans.get_mut(scan) {
                        s.robot_from_laser = match laser_id {
                            1 => Pose2::new(front_offset.unwrap_or(0.0), 0.0, 0.0),
                            // CARMEN's convention (localize, robot): the rear laser sits
                            // `rearlaser_offset` metres along the robot's backward axis.
                            2 => Pose2::new(-rear_offset.unwrap_or(0.0), 0.0, PI),
                            _ => Pose2::IDENTITY,
                        };
                    }
                }
            }
        }
        Ok(self.log)
    }

    /// A numeric PARAM, if `needed` and the log sets it; an error if it is set but not
    /// usable.
    fn param_f64_if(&self, needed: bool, name: &str, positive: bool) -> Result<Option<f64>, ParseError> {
        let Some(text) = self.log.params.get(name).filter(|_| needed) else {
            return Ok(None);
        };
        let bad = |message: String| ParseError::Field {
            path: self.log.source.clone(),
            line: self.param_lines.get(name).copied().unwrap_or(0),
            message_type: "PARAM".to_string(),
            field: name.to_string(),
            message,
        };
        let value = finite_f64(text).map_err(bad)?;
        if positive && value <= 0.0 {
            return Err(bad(format!("must be positive, got {value}")));
        }
        Ok(Some(value))
    }
}

fn is_understood(message_type: &str) -> bool {
    matches!(message_type, "ODOM" | "FLASER" | "RLASER" | "PARAM" | "ROBOTSEEN")
        || numbered(message_type, "ROBOTLASER").is_some()
        || numbered(message_type, "RAWLASER").is_some()
}

/// `ROBOTLASER2` -> Some(2) for prefix `ROBOTLASER`; ids 1..=4 only.
fn numbered(message_type: &str, prefix: &str) -> Option<u8> {
    match message_type.strip_prefix(prefix)? {
        "1" => Some(1),
        "2" => Some(2),
        "3" => Some(3),
        "4" => Some(4),
        _ => None,
    }
}

fn first_token(bytes: &[u8]) -> &[u8] {
    let start = bytes.iter().position(|b| !b.is_ascii_whitespace()).unwrap_or(bytes.len());
    let rest = &bytes[start..];
    let end = rest.iter().position(|b| b.is_ascii_whitespace()).unwrap_or(rest.len());
    &rest[..end]
}

/// A token for a message: lossily decoded and shortened, since it may be garbage.
fn lossy_token(bytes: &[u8]) -> String {
    quote(&String::from_utf8_lossy(bytes))
}

/// Shortens a token for a message, on a char boundary.
fn quote(token: &str) -> String {
    const MAX_CHARS: usize = 40;
    match token.char_indices().nth(MAX_CHARS) {
        Some((cut, _)) => format!("{}...", &token[..cut]),
        None => token.to_string(),
    }
}

fn finite_f64(token: &str) -> Result<f64, String> {
    match token.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(format!("expected a finite number, got '{}'", quote(token))),
        Err(_) => Err(format!("expected a number, got '{}'", quote(token))),
    }
}

fn finite_f32(token: &str) -> Result<f32, String> {
    match token.parse::<f32>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(format!("expected a finite number (f32), got '{}'", quote(token))),
        Err(_) => Err(format!("expected a number, got '{}'", quote(token))),
    }
}

fn count(token: &str) -> Result<usize, String> {
    match token.parse::<i64>() {
        Ok(v) if v < 0 => Err(format!("negative count {v}")),
        Ok(v) => match usize::try_from(v) {
            Ok(n) if n <= MAX_READINGS => Ok(n),
            _ => Err(format!("absurd count {v} (at most {MAX_READINGS} accepted)")),
        },
        Err(e) => match e.kind() {
            IntErrorKind::PosOverflow => Err(format!("absurd count '{}' (at most {MAX_READINGS} accepted)", quote(token))),
            IntErrorKind::NegOverflow => Err(format!("negative count '{}'", quote(token))),
            _ => Err(format!("expected a whole-number count, got '{}'", quote(token))),
        },
    }
}

/// A cursor over one line's tokens that names fields in its errors.
struct Fields<'a> {
    source: &'a str,
    line: usize,
    message_type: &'a str,
    tokens: &'a [&'a str],
    pos: usize,
    /// Whether a count field was read: a short line may then be a wrong count.
    counted: bool,
}

impl<'a> Fields<'a> {
    fn error(&self, field: &str, message: String) -> ParseError {
        ParseError::Field {
            path: self.source.to_string(),
            line: self.line,
            message_type: self.message_type.to_string(),
            field: field.to_string(),
            message,
        }
    }

    fn remaining(&self) -> usize {
        self.tokens.len().saturating_sub(self.pos)
    }

    fn missing(&self, field: &str) -> ParseError {
        let hint = if self.counted { "truncated line, or a count that does not match the fields" } else { "truncated line?" };
        self.error(
            field,
            format!(
                "missing: the line has only {} fields after {} ({hint})",
                self.tokens.len().saturating_sub(1),
                self.message_type
            ),
        )
    }

    fn next(&mut self, field: &str) -> Result<&'a str, ParseError> {
        match self.tokens.get(self.pos) {
            Some(token) => {
                self.pos += 1;
                Ok(token)
            }
            None => Err(self.missing(field)),
        }
    }

    fn f64(&mut self, field: &str) -> Result<f64, ParseError> {
        let token = self.next(field)?;
        finite_f64(token).map_err(|m| self.error(field, m))
    }

    fn count(&mut self, field: &str) -> Result<usize, ParseError> {
        let token = self.next(field)?;
        self.counted = true;
        count(token).map_err(|m| self.error(field, m))
    }

    fn pose(&mut self, names: [&str; 3]) -> Result<Pose2, ParseError> {
        let [x, y, theta] = names;
        Ok(Pose2::new(self.f64(x)?, self.f64(y)?, self.f64(theta)?))
    }

    /// `n` values named `item[i]`; the count was checked against MAX_READINGS, and
    /// the tokens are checked to be there before anything is allocated.
    fn values(&mut self, item: &str, n: usize, count_field: &str) -> Result<Vec<f32>, ParseError> {
        if self.remaining() < n {
            let have = self.remaining();
            return Err(self.error(
                &format!("{item}[{have}]"),
                format!(
                    "missing: the line ends after {have} of the {n} values that {count_field} \
                     declares (truncated line, or {count_field} does not match the fields)"
                ),
            ));
        }
        let mut out = Vec::with_capacity(n);
        for (i, token) in self.tokens[self.pos..self.pos + n].iter().enumerate() {
            out.push(finite_f32(token).map_err(|m| self.error(&format!("{item}[{i}]"), m))?);
        }
        self.pos += n;
        Ok(out)
    }

    /// `ipc_timestamp ipc_hostname logger_timestamp`; returns the IPC stamp.
    fn timestamps(&mut self) -> Result<f64, ParseError> {
        let stamp_secs = self.f64("ipc_timestamp")?;
        self.next("ipc_hostname")?;
        self.f64("logger_timestamp")?;
        Ok(stamp_secs)
    }

    fn end(&self) -> Result<(), ParseError> {
        let extra = self.remaining();
        if extra == 0 {
            return Ok(());
        }
        let first = self.tokens.get(self.pos).copied().unwrap_or("");
        Err(self
            .error("logger_timestamp", format!("{extra} unexpected field(s) after the last field (first: '{}')", quote(first))))
    }
}

fn parse_odom(f: &mut Fields) -> Result<OdomRecord, ParseError> {
    let pose = f.pose(["x", "y", "theta"])?;
    f.f64("tv")?;
    f.f64("rv")?;
    f.f64("accel")?;
    let stamp_secs = f.timestamps()?;
    f.end()?;
    Ok(OdomRecord { stamp_secs, line: f.line, pose })
}

fn parse_robotseen(f: &mut Fields) -> Result<RobotSeen, ParseError> {
    let observed = f.next("observed")?;
    let observed_in_observer = f.pose(["x", "y", "theta"])?;
    let stamp_secs = f.timestamps()?;
    f.end()?;
    Ok(RobotSeen { stamp_secs, line: f.line, observed: observed.to_string(), observed_in_observer })
}

/// The beam step of FLASER/RLASER scans, which carry no angles (see the module doc).
pub fn flaser_angle_increment_rad(num_readings: usize) -> f64 {
    match num_readings {
        0 | 1 => 0.0,
        180 => PI / 180.0,
        360 => PI / 360.0,
        n => PI / (n - 1) as f64,
    }
}

fn parse_flaser(f: &mut Fields, laser_id: u8) -> Result<LaserScan, ParseError> {
    let n = f.count("num_readings")?;
    // The layout is fixed once n is known, so a wrong count is caught here rather
    // than as a shifted field further on.
    let expected = n + FLASER_TRAILER.len();
    let have = f.remaining();
    if have > expected {
        return Err(f.error(
            "num_readings",
            format!("declares {n} readings, but {have} fields follow it (expected {n} + {} = {expected})", FLASER_TRAILER.len()),
        ));
    }
    if have < expected {
        // Name the first field the line lacks, by position.
        let field = match FLASER_TRAILER.get(have.saturating_sub(n)) {
            Some(name) if have >= n => (*name).to_string(),
            _ => format!("range[{have}]"),
        };
        return Err(f.error(
            &field,
            format!(
                "missing: {have} fields follow num_readings = {n}, which needs {expected} \
                 (truncated line, or num_readings does not match the readings)"
            ),
        ));
    }
    let ranges_m = f.values("range", n, "num_readings")?;
    let [x, y, theta, odom_x, odom_y, odom_theta, ..] = FLASER_TRAILER;
    let world_from_laser = f.pose([x, y, theta])?;
    let world_from_robot = f.pose([odom_x, odom_y, odom_theta])?;
    let stamp_secs = f.timestamps()?;
    f.end()?;
    Ok(LaserScan {
        stamp_secs,
        line: f.line,
        laser_id,
        angle_min_rad: -PI / 2.0,
        angle_increment_rad: flaser_angle_increment_rad(n),
        max_range_m: FLASER_DEFAULT_MAX_RANGE_M, // PARAM override applied at the end
        ranges_m,
        robot_from_laser: world_from_robot.between(&world_from_laser),
        odom: Some(world_from_robot),
    })
}

/// The header shared by ROBOTLASER and RAWLASER, through the remissions.
struct LaserHeader {
    start_angle_rad: f64,
    angular_resolution_rad: f64,
    maximum_range_m: f64,
    ranges_m: Vec<f32>,
}

fn parse_laser_header(f: &mut Fields, trailer_len: usize) -> Result<LaserHeader, ParseError> {
    f.f64("laser_type")?;
    let start_angle_rad = f.f64("start_angle")?;
    f.f64("field_of_view")?;
    let angular_resolution_rad = f.f64("angular_resolution")?;
    let maximum_range_m = f.f64("maximum_range")?;
    f.f64("accuracy")?;
    f.f64("remission_mode")?;
    let n = f.count("num_readings")?;
    if maximum_range_m <= 0.0 {
        // Every reading would count as "no return": a silent empty map otherwise.
        return Err(f.error("maximum_range", format!("must be positive, got {maximum_range_m}")));
    }
    if n > 1 && angular_resolution_rad == 0.0 {
        return Err(f.error("angular_resolution", format!("is 0 for {n} readings")));
    }
    let ranges_m = f.values("range", n, "num_readings")?;
    let m = f.count("num_remissions").map_err(|e| match e {
        ParseError::Field { path, line, message_type, field, message } => ParseError::Field {
            path,
            line,
            message_type,
            field,
            message: format!("{message} (does num_readings = {n} match the ranges?)"),
        },
        other => other,
    })?;
    // Too few fields is reported as the first missing one; too many can only be a
    // count that does not match.
    if f.remaining() > m + trailer_len {
        return Err(f.error(
            "num_remissions",
            format!(
                "num_readings = {n} and num_remissions = {m} leave {} fields for the {trailer_len} \
                 after the remissions; the counts do not match the line",
                f.remaining() - m
            ),
        ));
    }
    // Remissions are validated but not kept: nothing downstream uses them.
    f.values("remission", m, "num_remissions")?;
    Ok(LaserHeader { start_angle_rad, angular_resolution_rad, maximum_range_m, ranges_m })
}

fn parse_robotlaser(f: &mut Fields, laser_id: u8) -> Result<LaserScan, ParseError> {
    let header = parse_laser_header(f, ROBOTLASER_TRAILER_LEN)?;
    let world_from_laser = f.pose(["laser_pose_x", "laser_pose_y", "laser_pose_theta"])?;
    let world_from_robot = f.pose(["robot_pose_x", "robot_pose_y", "robot_pose_theta"])?;
    for field in ["laser_tv", "laser_rv", "forward_safety_dist", "side_safety_dist", "turn_axis"] {
        f.f64(field)?;
    }
    let stamp_secs = f.timestamps()?;
    f.end()?;
    Ok(LaserScan {
        stamp_secs,
        line: f.line,
        laser_id,
        angle_min_rad: header.start_angle_rad,
        angle_increment_rad: header.angular_resolution_rad,
        max_range_m: header.maximum_range_m,
        ranges_m: header.ranges_m,
        robot_from_laser: world_from_robot.between(&world_from_laser),
        odom: Some(world_from_robot),
    })
}

fn parse_rawlaser(f: &mut Fields, laser_id: u8) -> Result<LaserScan, ParseError> {
    let header = parse_laser_header(f, RAWLASER_TRAILER_LEN)?;
    let stamp_secs = f.timestamps()?;
    f.end()?;
    Ok(LaserScan {
        stamp_secs,
        line: f.line,
        laser_id,
        angle_min_rad: header.start_angle_rad,
        angle_increment_rad: header.angular_resolution_rad,
        max_range_m: header.maximum_range_m,
        ranges_m: header.ranges_m,
        robot_from_laser: Pose2::IDENTITY, // PARAM offsets applied at the end
        odom: None,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)] // a panic is how a test fails
mod tests {
    use super::*;
    use std::io::Write as _;

    fn parse(text: &str) -> Result<CarmenLog, ParseError> {
        parse_carmen(text.as_bytes(), "test.clf")
    }

    fn parse_err(text: &str) -> ParseError {
        match parse(text) {
            Ok(log) => panic!("expected an error, parsed {} scans", log.scans.len()),
            Err(e) => e,
        }
    }

    /// Asserts a Field error on `line` naming `field`, and that both show in the text.
    fn assert_field_error(text: &str, line: usize, field: &str) -> String {
        let e = parse_err(text);
        let shown = e.to_string();
        match &e {
            ParseError::Field { line: l, field: f, path, .. } => {
                assert_eq!((*l, f.as_str(), path.as_str()), (line, field, "test.clf"), "{shown}");
            }
            other => panic!("expected a Field error, got {other:?}"),
        }
        assert!(shown.contains(&format!("test.clf:{line}:")), "{shown}");
        assert!(shown.contains(&format!("'{field}'")), "{shown}");
        shown
    }

    fn ranges(n: usize) -> String {
        (0..n).map(|i| format!("{:.2}", 1.0 + i as f64 * 0.01)).collect::<Vec<_>>().join(" ")
    }

    fn flaser(kind: &str, n: usize, laser: Pose2, odom: Pose2, t: f64) -> String {
        format!(
            "{kind} {n} {} {} {} {} {} {} {} {t} nohost {t}",
            ranges(n),
            laser.x,
            laser.y,
            laser.theta,
            odom.x,
            odom.y,
            odom.theta
        )
    }

    fn robotlaser(id: u8, n: usize, remissions: usize, laser: Pose2, robot: Pose2, t: f64) -> String {
        format!(
            "ROBOTLASER{id} 0 -1.5 3.0 0.02 30.0 0.01 0 {n} {} {remissions} {} {} {} {} {} {} {} \
             0.1 0.2 0.3 0.4 0.5 {t} nohost {t}",
            ranges(n),
            ranges(remissions),
            laser.x,
            laser.y,
            laser.theta,
            robot.x,
            robot.y,
            robot.theta
        )
    }

    fn rawlaser(id: u8, n: usize, t: f64) -> String {
        format!("RAWLASER{id} 0 -1.25 2.5 0.02 40.0 0.01 0 {n} {} 0 {t} nohost {t}", ranges(n))
    }

    fn close(a: &Pose2, b: &Pose2) -> bool {
        (a.x - b.x).abs() < 1e-9 && (a.y - b.y).abs() < 1e-9 && normalize_angle(a.theta - b.theta).abs() < 1e-9
    }

    #[test]
    fn flaser_fields_and_mount_pose() {
        let odom = Pose2::new(1.0, 2.0, PI / 2.0);
        // Laser 0.1 m ahead of the robot, which faces +y.
        let laser = odom * Pose2::new(0.1, 0.0, 0.0);
        let text = format!("# comment\n\n   \n{}\n", flaser("FLASER", 180, laser, odom, 12.5));
        let log = parse(&text).unwrap();
        assert_eq!(log.line_count, 4);
        assert_eq!(log.scans.len(), 1);
        let s = &log.scans[0];
        assert_eq!((s.line, s.laser_id, s.ranges_m.len()), (4, 1, 180));
        assert_eq!(s.stamp_secs, 12.5);
        assert_eq!(s.ranges_m[17], 1.17);
        assert_eq!(s.angle_min_rad, -PI / 2.0);
        assert_eq!(s.max_range_m, FLASER_DEFAULT_MAX_RANGE_M);
        assert!(close(&s.odom.unwrap(), &odom));
        assert!(close(&s.robot_from_laser, &Pose2::new(0.1, 0.0, 0.0)), "{:?}", s.robot_from_laser);
        assert!(log.skipped.is_empty());
    }

    #[test]
    fn flaser_angle_increments() {
        let deg = PI / 180.0;
        // 180/360: full-span SICK scans with the last beam dropped (1° / 0.5° steps).
        assert!((flaser_angle_increment_rad(180) - deg).abs() < 1e-15);
        assert!((flaser_angle_increment_rad(181) - deg).abs() < 1e-15);
        assert!((flaser_angle_increment_rad(360) - deg / 2.0).abs() < 1e-15);
        assert!((flaser_angle_increment_rad(361) - deg / 2.0).abs() < 1e-15);
        assert!((flaser_angle_increment_rad(91) - 2.0 * deg).abs() < 1e-15);
        assert_eq!(flaser_angle_increment_rad(0), 0.0);
        assert_eq!(flaser_angle_increment_rad(1), 0.0);
        let log = parse(&flaser("FLASER", 361, Pose2::IDENTITY, Pose2::IDENTITY, 1.0)).unwrap();
        let s = &log.scans[0];
        assert!((s.beam_angle_rad(360) - PI / 2.0).abs() < 1e-12);
        assert!((s.beam_angle_rad(180)).abs() < 1e-12);
    }

    #[test]
    fn rlaser_is_laser_2_facing_back() {
        let odom = Pose2::new(-3.0, 4.0, 0.3);
        let laser = odom * Pose2::new(-0.2, 0.0, PI);
        let log = parse(&flaser("RLASER", 181, laser, odom, 1.0)).unwrap();
        let s = &log.scans[0];
        assert_eq!(s.laser_id, 2);
        assert!(close(&s.robot_from_laser, &Pose2::new(-0.2, 0.0, PI)), "{:?}", s.robot_from_laser);
        assert_eq!(log.scans_of(1).len(), 0);
        assert_eq!(log.scans_of(2).len(), 1);
    }

    #[test]
    fn max_range_params_apply_even_when_late() {
        let front = flaser("FLASER", 10, Pose2::IDENTITY, Pose2::IDENTITY, 1.0);
        let rear = flaser("RLASER", 10, Pose2::IDENTITY, Pose2::IDENTITY, 1.0);
        let text = format!("PARAM robot_front_laser_max 50.0 nohost 0\n{front}\n{rear}\nPARAM robot_rear_laser_max 20 h 0\n");
        let log = parse(&text).unwrap();
        assert_eq!(log.scans[0].max_range_m, 50.0);
        assert_eq!(log.scans[1].max_range_m, 20.0);
        assert_eq!(log.params.get("robot_front_laser_max").map(String::as_str), Some("50.0"));
        // Without the PARAMs, the default.
        let log = parse(&format!("{front}\n{rear}\n")).unwrap();
        assert!(log.scans.iter().all(|s| s.max_range_m == FLASER_DEFAULT_MAX_RANGE_M));
    }

    #[test]
    fn bad_param_value_is_an_error_when_used() {
        let front = flaser("FLASER", 3, Pose2::IDENTITY, Pose2::IDENTITY, 1.0);
        let shown = assert_field_error(&format!("PARAM robot_front_laser_max fast\n{front}\n"), 1, "robot_front_laser_max");
        assert!(shown.contains("'fast'"), "{shown}");
        assert_field_error(&format!("{front}\nPARAM robot_front_laser_max -5\n"), 2, "robot_front_laser_max");
        // An unused PARAM may hold anything.
        let log = parse(&format!("PARAM robot_frontlaser_offset fast\n{front}\n")).unwrap();
        assert_eq!(log.params.len(), 1);
    }

    #[test]
    fn odom_records() {
        let text = format!(
            "ODOM 1.5 -2.0 0.25 0.3 0.01 0 100.25 nohost 100.3\n{}\n",
            flaser("FLASER", 2, Pose2::IDENTITY, Pose2::IDENTITY, 1.0)
        );
        let log = parse(&text).unwrap();
        assert_eq!(log.odometry.len(), 1);
        let o = &log.odometry[0];
        assert_eq!((o.line, o.stamp_secs), (1, 100.25));
        assert!(close(&o.pose, &Pose2::new(1.5, -2.0, 0.25)));
    }

    #[test]
    fn robotlaser_fields() {
        let robot = Pose2::new(5.0, 1.0, -2.0);
        let laser = robot * Pose2::new(0.22, 0.0, 0.0);
        let text = format!(
            "{}\n{}\n",
            robotlaser(1, 5, 5, laser, robot, 7.0),
            robotlaser(2, 4, 0, robot * Pose2::new(-0.1, 0.05, PI), robot, 8.0)
        );
        let log = parse(&text).unwrap();
        let s = &log.scans[0];
        assert_eq!((s.laser_id, s.line, s.ranges_m.len()), (1, 1, 5));
        assert_eq!((s.angle_min_rad, s.angle_increment_rad, s.max_range_m), (-1.5, 0.02, 30.0));
        assert_eq!(s.stamp_secs, 7.0);
        assert!(close(&s.robot_from_laser, &Pose2::new(0.22, 0.0, 0.0)), "{:?}", s.robot_from_laser);
        assert!(close(&s.odom.unwrap(), &robot));
        let s = &log.scans[1];
        assert_eq!((s.laser_id, s.ranges_m.len()), (2, 4));
        assert!(close(&s.robot_from_laser, &Pose2::new(-0.1, 0.05, PI)));
    }

    #[test]
    fn rawlaser_mount_from_params() {
        let text = format!(
            "PARAM robot_frontlaser_offset 0.3\nPARAM robot_rearlaser_offset 0.1\n{}\n{}\n{}\n",
            rawlaser(1, 3, 1.0),
            rawlaser(2, 3, 1.1),
            rawlaser(3, 0, 1.2),
        );
        let log = parse(&text).unwrap();
        let ids: Vec<u8> = log.scans.iter().map(|s| s.laser_id).collect();
        assert_eq!(ids, vec![1, 2, 3]);
        assert!(log.scans.iter().all(|s| s.odom.is_none()));
        assert!(close(&log.scans[0].robot_from_laser, &Pose2::new(0.3, 0.0, 0.0)));
        assert!(close(&log.scans[1].robot_from_laser, &Pose2::new(-0.1, 0.0, PI)));
        assert!(close(&log.scans[2].robot_from_laser, &Pose2::IDENTITY));
        assert_eq!(log.scans[0].angle_min_rad, -1.25);
        assert_eq!(log.scans[0].max_range_m, 40.0);
        assert!(log.scans[2].ranges_m.is_empty());
        // No PARAMs: identity mount.
        let log = parse(&rawlaser(1, 3, 1.0)).unwrap();
        assert!(close(&log.scans[0].robot_from_laser, &Pose2::IDENTITY));
    }

    #[test]
    fn robotseen_detections() {
        let text = format!("ROBOTSEEN robot_b 2.0 -1.0 0.5 33.5 hostA 33.6\n{}\n", rawlaser(1, 1, 1.0));
        let log = parse(&text).unwrap();
        let d = &log.detections[0];
        assert_eq!((d.observed.as_str(), d.line, d.stamp_secs), ("robot_b", 1, 33.5));
        assert!(close(&d.observed_in_observer, &Pose2::new(2.0, -1.0, 0.5)));
    }

    #[test]
    fn unknown_types_are_counted() {
        let text = format!(
            "TRUEPOS 1 2 3 4 5 6 7 h 8\nSYNC x\nTRUEPOS \u{ff}\nNMEAGGA\nROBOTLASER0 1 2\n{}\nTRUEPOS\n",
            rawlaser(1, 1, 1.0)
        );
        let log = parse(&text).unwrap();
        let skipped: Vec<(&str, usize)> = log.skipped.iter().map(|(k, v)| (k.as_str(), *v)).collect();
        assert_eq!(skipped, vec![("NMEAGGA", 1), ("ROBOTLASER0", 1), ("SYNC", 1), ("TRUEPOS", 3)]);
        assert_eq!(log.line_count, 7);
    }

    #[test]
    fn crlf_tabs_and_leading_space() {
        let line = rawlaser(1, 2, 1.0).replace(' ', "\t");
        let log = parse(&format!("  # c\r\n\t{line}\r\n\r\n")).unwrap();
        assert_eq!(log.scans[0].line, 2);
        assert_eq!(log.scans[0].ranges_m, vec![1.0, 1.01]);
        assert_eq!(log.line_count, 3);
    }

    #[test]
    fn truncated_lines_name_the_missing_field() {
        let shown = assert_field_error("ODOM 1 2 3 0 0 0 5.0 nohost\n", 1, "logger_timestamp");
        assert!(shown.contains("missing"), "{shown}");
        assert_field_error("ODOM 1 2 3 0\n", 1, "rv");
        assert_field_error("ODOM\n", 1, "x");
        let full = flaser("FLASER", 5, Pose2::IDENTITY, Pose2::IDENTITY, 1.0);
        let tokens: Vec<&str> = full.split(' ').collect();
        // Cut after odom_x: the next field is odom_y.
        let cut = tokens[..tokens.len() - 5].join(" ");
        assert_field_error(&format!("# x\n{cut}\n"), 2, "odom_y");
        // Cut in the ranges.
        let cut = tokens[..5].join(" ");
        let shown = assert_field_error(&cut, 1, "range[3]");
        assert!(shown.contains("num_readings"), "{shown}");
        assert_field_error("FLASER\n", 1, "num_readings");
        let rl = robotlaser(1, 4, 2, Pose2::IDENTITY, Pose2::IDENTITY, 1.0);
        let tokens: Vec<&str> = rl.split(' ').collect();
        assert_field_error(&tokens[..tokens.len() - 13].join(" "), 1, "laser_pose_y");
        assert_field_error(&tokens[..4].join(" "), 1, "angular_resolution");
        assert_field_error(&tokens[..tokens.len() - 15].join(" "), 1, "remission[1]");
        assert_field_error("PARAM name_only\n", 1, "value");
        assert_field_error("ROBOTSEEN\n", 1, "observed");
    }

    #[test]
    fn non_numbers_name_the_field() {
        let mut tokens: Vec<String> =
            flaser("FLASER", 30, Pose2::IDENTITY, Pose2::IDENTITY, 1.0).split(' ').map(str::to_string).collect();
        let n = tokens.len();
        let mut with = |i: usize, v: &str| {
            let old = std::mem::replace(&mut tokens[i], v.to_string());
            let line = tokens.join(" ");
            tokens[i] = old;
            line
        };
        let shown = assert_field_error(&with(2 + 17, "1.2.3"), 1, "range[17]");
        assert!(shown.contains("'1.2.3'"), "{shown}");
        assert_field_error(&with(n - 4, "north"), 1, "odom_theta");
        assert_field_error(&with(n - 3, "12:00"), 1, "ipc_timestamp");
        assert_field_error(&with(n - 1, "x"), 1, "logger_timestamp");
        assert_field_error(&with(1, "30.0"), 1, "num_readings");
        assert_field_error(&with(1, "thirty"), 1, "num_readings");
        assert_field_error("ODOM 1 2 3 0 0 0 NaN nohost 5\n", 1, "ipc_timestamp");
    }

    #[test]
    fn non_finite_numbers_are_rejected() {
        for bad in ["nan", "NaN", "inf", "-inf", "infinity", "1e400"] {
            let line = format!("ODOM 1 2 {bad} 0 0 0 5.0 nohost 5.0");
            let shown = assert_field_error(&line, 1, "theta");
            assert!(shown.contains("finite"), "{shown}");
        }
        // A range must fit f32.
        let line = flaser("FLASER", 3, Pose2::IDENTITY, Pose2::IDENTITY, 1.0).replacen("1.01", "1e39", 1);
        assert_field_error(&line, 1, "range[1]");
    }

    #[test]
    fn counts_that_do_not_match() {
        let line = flaser("FLASER", 5, Pose2::IDENTITY, Pose2::IDENTITY, 1.0);
        // Declares 4 but carries 5 readings: one field too many.
        let shown = assert_field_error(&line.replacen("FLASER 5", "FLASER 4", 1), 1, "num_readings");
        assert!(shown.contains("declares 4"), "{shown}");
        // Declares 6 but carries 5: the last field is missing.
        let shown = assert_field_error(&line.replacen("FLASER 5", "FLASER 6", 1), 1, "logger_timestamp");
        assert!(shown.contains("num_readings = 6"), "{shown}");
        // ROBOTLASER: an extra range lands on num_remissions.
        let rl = robotlaser(1, 3, 0, Pose2::IDENTITY, Pose2::IDENTITY, 1.0);
        let shown = assert_field_error(&rl.replacen(" 0 3 ", " 0 2 ", 1), 1, "num_remissions");
        assert!(shown.contains("num_readings"), "{shown}");
        // ... or too many fields after a plausible num_remissions.
        let rl = robotlaser(1, 3, 0, Pose2::IDENTITY, Pose2::IDENTITY, 1.0);
        assert_field_error(&rl.replacen(" 1.02 0 ", " 1.02 0 5 ", 1), 1, "num_remissions");
        assert_field_error("ODOM 1 2 3 0 0 0 5.0 nohost 5.0 extra\n", 1, "logger_timestamp");
    }

    #[test]
    fn negative_and_absurd_counts() {
        let shown = assert_field_error("FLASER -3 1 2 3\n", 1, "num_readings");
        assert!(shown.contains("negative"), "{shown}");
        for huge in ["100001", "4294967296", "99999999999999999999999999"] {
            let shown = assert_field_error(&format!("FLASER {huge} 1 2 3\n"), 1, "num_readings");
            assert!(shown.contains("absurd"), "{shown}");
        }
        // Large but allowed: refused for missing fields, before allocating.
        assert_field_error("FLASER 99999 1 2 3\n", 1, "range[3]");
        let rl = robotlaser(1, 2, 0, Pose2::IDENTITY, Pose2::IDENTITY, 1.0);
        assert_field_error(&rl.replacen(" 1.01 0 ", " 1.01 -1 ", 1), 1, "num_remissions");
    }

    #[test]
    fn bad_geometry_fields() {
        let rl = robotlaser(1, 3, 0, Pose2::IDENTITY, Pose2::IDENTITY, 1.0);
        assert_field_error(&rl.replacen(" 30.0 ", " 0 ", 1), 1, "maximum_range");
        assert_field_error(&rl.replacen(" 0.02 ", " 0 ", 1), 1, "angular_resolution");
    }

    #[test]
    fn invalid_utf8_reports_the_line() {
        let mut bytes = b"# ok\nODOM 1 2 3 0 0 0 5.0 nohost 5.0\nODOM 1 2 \xff\xfe 0 0 0 5.0 nohost 5.0\n".to_vec();
        let e = parse_carmen(bytes.as_slice(), "bin.clf").err().unwrap();
        let shown = e.to_string();
        assert_eq!(e.line(), Some(3), "{shown}");
        assert!(shown.starts_with("bin.clf:3: ODOM field 'text'"), "{shown}");
        assert!(shown.contains("UTF-8") && shown.contains("field 3"), "{shown}");
        // In the message type itself.
        bytes = b"FL\xc3SER 1 2\n".to_vec();
        let e = parse_carmen(bytes.as_slice(), "bin.clf").err().unwrap();
        assert_eq!(e.line(), Some(1));
        // Comments may hold anything.
        let mut bytes = b"# Z\xfcrich \xff\n".to_vec();
        bytes.extend_from_slice(rawlaser(1, 1, 1.0).as_bytes());
        assert!(parse_carmen(bytes.as_slice(), "latin1.clf").is_ok());
    }

    #[test]
    fn empty_and_scanless_files() {
        for text in ["", "\n\n", "# only a comment\n"] {
            let e = parse_err(text);
            assert!(matches!(e, ParseError::Empty { .. }), "{e:?}");
            assert!(e.to_string().contains("no laser scans in test.clf"), "{e}");
        }
        let e = parse_err("ODOM 1 2 3 0 0 0 5.0 nohost 5.0\nSYNC 1\n");
        let shown = e.to_string();
        assert!(matches!(e, ParseError::Empty { .. }), "{e:?}");
        assert!(shown.contains("no laser scans in test.clf") && shown.contains("1 ODOM"), "{shown}");
        assert!(shown.contains("1 SYNC skipped"), "{shown}");
    }

    #[test]
    fn overlong_line_is_refused() {
        let mut bytes = vec![b'1'; MAX_LINE_BYTES + 10];
        bytes[..7].copy_from_slice(b"FLASER ");
        let e = parse_carmen(bytes.as_slice(), "long.clf").err().unwrap();
        assert_eq!(e.line(), Some(1));
        assert!(e.to_string().contains("longer than"), "{e}");
    }

    fn temp_path(name: &str) -> std::path::PathBuf {
        std::env::temp_dir().join(format!("fleetslam-carmen-{}-{name}", std::process::id()))
    }

    fn sample_log() -> String {
        format!(
            "# sample\nODOM 0 0 0 0 0 0 1.0 nohost 1.0\n{}\n{}\n",
            flaser("FLASER", 180, Pose2::IDENTITY, Pose2::IDENTITY, 1.5),
            flaser("FLASER", 180, Pose2::IDENTITY, Pose2::new(1.0, 0.0, 0.0), 2.5)
        )
    }

    fn gzip(bytes: &[u8]) -> Vec<u8> {
        let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
        enc.write_all(bytes).unwrap();
        enc.finish().unwrap()
    }

    #[test]
    fn plain_and_gzip_files() {
        let text = sample_log();
        let plain = temp_path("plain.clf");
        std::fs::write(&plain, &text).unwrap();
        // Compressed, but named as if plain: detected by the magic bytes.
        let gz = temp_path("compressed.clf");
        std::fs::write(&gz, gzip(text.as_bytes())).unwrap();
        // Two concatenated gzip members (as `cat a.gz b.gz` makes).
        let (first, second) = text.split_at(text.len() / 2);
        let mut multi = gzip(first.as_bytes());
        multi.extend(gzip(second.as_bytes()));
        let multi_path = temp_path("multi.clf.gz");
        std::fs::write(&multi_path, multi).unwrap();

        let a = read_carmen(&plain).unwrap();
        let b = read_carmen(&gz).unwrap();
        let c = read_carmen(&multi_path).unwrap();
        assert_eq!(a.scans.len(), 2);
        assert_eq!(a.odometry.len(), 1);
        assert_eq!((a.scans.clone(), a.odometry.clone()), (b.scans.clone(), b.odometry.clone()));
        assert_eq!((a.scans, a.line_count), (c.scans, c.line_count));
        assert_eq!(b.source, gz.display().to_string());

        // A truncated gzip stream is an I/O error naming the file.
        let bytes = gzip(text.as_bytes());
        let cut_path = temp_path("cut.clf.gz");
        std::fs::write(&cut_path, &bytes[..bytes.len() / 2]).unwrap();
        let e = read_carmen(&cut_path).err().unwrap();
        assert!(matches!(e, ParseError::Io { .. }), "{e:?}");
        assert!(e.to_string().contains("cut.clf.gz"), "{e}");

        // One-byte and empty files.
        let tiny = temp_path("tiny.clf");
        std::fs::write(&tiny, [0x1f]).unwrap();
        assert!(matches!(read_carmen(&tiny), Err(ParseError::Empty { .. })));
        std::fs::write(&tiny, []).unwrap();
        assert!(matches!(read_carmen(&tiny), Err(ParseError::Empty { .. })));

        for p in [plain, gz, multi_path, cut_path, tiny] {
            let _ = std::fs::remove_file(p);
        }
    }

    #[test]
    fn missing_file_is_io_error_with_path() {
        let path = temp_path("does-not-exist.clf");
        let e = read_carmen(&path).err().unwrap();
        assert!(matches!(&e, ParseError::Io { source, .. } if source.kind() == io::ErrorKind::NotFound));
        assert!(e.to_string().starts_with(&path.display().to_string()), "{e}");
    }

    #[test]
    fn scan_odometry_interpolates_odom_records() {
        // ODOM deliberately out of time order; the angle crosses +-pi.
        let text = format!(
            "ODOM 1 0 -3.0 0 0 0 2.0 nohost 2.0\n\
             {}\n\
             ODOM 0 0 3.0 0 0 0 1.0 nohost 1.0\n\
             {}\n{}\n{}\n{}\n",
            rawlaser(1, 2, 1.5),
            rawlaser(1, 2, 0.5),
            rawlaser(1, 2, 9.0),
            rawlaser(1, 2, 1.0),
            flaser("FLASER", 2, Pose2::new(7.0, 7.0, 0.0), Pose2::new(7.0, 7.0, 0.0), 1.5),
        );
        let log = parse(&text).unwrap();
        let scans = log.scans_of(1);
        assert_eq!(scans.len(), 5);
        let poses = log.scan_odometry(&scans).unwrap();
        // Midway: x halfway, heading halfway along the short arc through pi.
        let mid_theta = 3.0 + 0.5 * (2.0 * PI - 6.0);
        assert!(close(&poses[0], &Pose2::new(0.5, 0.0, mid_theta)), "{:?}", poses[0]);
        assert!(poses[0].theta.abs() > 3.0);
        // Clamped before the first and after the last record; exact at a record.
        assert!(close(&poses[1], &Pose2::new(0.0, 0.0, 3.0)));
        assert!(close(&poses[2], &Pose2::new(1.0, 0.0, -3.0)));
        assert!(close(&poses[3], &Pose2::new(0.0, 0.0, 3.0)));
        // A message's own odometry wins.
        assert!(close(&poses[4], &Pose2::new(7.0, 7.0, 0.0)));
    }

    #[test]
    fn scan_odometry_without_any_odometry_is_an_error() {
        let log = parse(&format!("{}\n{}\n", rawlaser(1, 2, 1.0), rawlaser(1, 2, 2.0))).unwrap();
        let e = log.scan_odometry(&log.scans_of(1)).err().unwrap();
        let shown = e.to_string();
        assert!(matches!(e, ParseError::Empty { .. }), "{e:?}");
        assert!(shown.starts_with("test.clf:") && shown.contains("line 1"), "{shown}");
        // Scans that carry odometry need no ODOM records.
        let log = parse(&flaser("FLASER", 2, Pose2::IDENTITY, Pose2::IDENTITY, 1.0)).unwrap();
        assert_eq!(log.scan_odometry(&log.scans_of(1)).unwrap().len(), 1);
        assert!(log.scan_odometry(&[]).unwrap().is_empty());
    }
}
