//! `cargo fuzz run carmen_parse`: the CARMEN reader must return Ok or Err, never
//! panic, on any bytes. Seed it with a few real log lines for speed:
//! `mkdir -p corpus/carmen_parse && zcat ../../shared/datasets/intel.clf.gz | head -20 > corpus/carmen_parse/intel`.
#![no_main]

use fleetslam::io::carmen::parse_carmen;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(log) = parse_carmen(data, "fuzz.clf") {
        // Interpolation must not panic either.
        let _ = log.scan_odometry(&log.scans_of(1));
    }
});
