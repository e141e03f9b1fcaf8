//! Helpers shared by the integration tests.

use std::path::PathBuf;

/// The shared datasets folder beside the checkout, or None (saying so) where it is
/// absent, so the real-log tests skip instead of failing on a user's machine.
pub fn datasets() -> Option<PathBuf> {
    let dir = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/datasets"));
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!("SKIPPED: {} is absent; the real-log tests need the shared datasets", dir.display());
        None
    }
}
