// pyo3 0.22 macros test a `gil-refs` feature this crate does not declare, and their
// #[pymethods] expansion converts each PyErr into itself (clippy's useless_conversion).
#![allow(unexpected_cfgs)]
#![allow(clippy::useless_conversion)]

//! Python bindings: type conversion and errors to exceptions, nothing else.
//! Long work runs with the GIL released.

use fleetslam::config::Config;
use fleetslam::input::InputError;
use fleetslam::io::arrays::LogArrays;
use fleetslam::io::carmen::{read_carmen as read_carmen_log, CarmenLog, ScanOdometry};
use fleetslam::slam::{SingleRobotMapper, SlamError};
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::create_exception;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::PathBuf;
use std::sync::Arc;

mod sim;
mod team;

// Rust's allocations in this module only (see Cargo.toml); Python keeps its own.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

create_exception!(
    _native,
    LogFormatError,
    PyValueError,
    "A log file that cannot be read; the message names the file, line and field."
);
create_exception!(
    _native,
    ConfigError,
    PyValueError,
    "A config that cannot be used; the message names the file, section and field."
);
create_exception!(
    _native,
    InternalError,
    pyo3::exceptions::PyRuntimeError,
    "A bug in the engine (a Rust panic), caught at the boundary; the message names the input it was working on."
);

/// Runs engine code on `input`, a panic becoming an InternalError that names the
/// input (never a PanicException across the boundary).
pub(crate) fn guarded<T>(input: &str, f: impl FnOnce() -> T) -> PyResult<T> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).map_err(|payload| {
        let what = payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "a panic".to_string());
        InternalError::new_err(format!(
            "{input}: internal error in the engine ({what}); this is a bug in fleetslam, please report it with this input"
        ))
    })
}

/// The dict of loop closing's counts and seconds (`close_loops`, one robot or a team).
pub(crate) fn loop_stats_dict<'py>(py: Python<'py>, l: &fleetslam::loops::LoopStats) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new_bound(py);
    d.set_item("keyframes", l.keyframes)?;
    d.set_item("matches_tried", l.matches_tried)?;
    d.set_item("motion_edges", l.motion_edges)?;
    d.set_item("shape_edges", l.shape_edges)?;
    d.set_item("loop_edges", l.loop_edges)?;
    d.set_item("cross_robot_edges", l.cross_robot_edges)?;
    d.set_item("encounter_edges", l.encounter_edges)?;
    d.set_item("rejected_encounters", l.rejected_encounters)?;
    d.set_item("wide_matches_tried", l.wide_matches_tried)?;
    d.set_item("wide_edges", l.wide_edges)?;
    d.set_item("secs", l.secs)?;
    Ok(d)
}

/// A log that gives no input: a format error (it names the file, line and field).
pub(crate) fn input_err(e: InputError) -> PyErr {
    LogFormatError::new_err(e.to_string())
}

pub(crate) fn to_py_err(e: SlamError) -> PyErr {
    match e {
        SlamError::Input(e) => input_err(e),
        SlamError::Config(e) => ConfigError::new_err(e.to_string()),
    }
}

/// The defaults of every config section, as TOML.
#[pyfunction]
fn default_config_toml() -> String {
    Config::default().to_toml()
}

/// Parses a TOML config over the defaults and returns the complete config as TOML.
#[pyfunction]
#[pyo3(signature = (text, source_name = "config"))]
fn resolve_config(text: &str, source_name: &str) -> PyResult<String> {
    Config::from_toml(text, source_name).map(|c| c.to_toml()).map_err(|e| ConfigError::new_err(e.to_string()))
}

/// A parsed CARMEN log.
#[pyclass(frozen, name = "CarmenLog")]
pub(crate) struct PyCarmenLog {
    pub(crate) inner: Arc<CarmenLog>,
}

#[pymethods]
impl PyCarmenLog {
    #[getter]
    fn source(&self) -> String {
        self.inner.source.clone()
    }
    /// The log as CARMEN lines (ODOM, ROBOTLASER1 for laser `laser_id`, ROBOTSEEN),
    /// in time order, without newlines.
    /// Scans without odometry of their own get it as `scan_odometry` says
    /// ("interpolate" or "latest", as `[input] scan_odometry`).
    #[pyo3(signature = (laser_id = 1, host = "fleetslam", scan_odometry = "interpolate"))]
    fn carmen_lines(&self, laser_id: u8, host: &str, scan_odometry: &str) -> PyResult<Vec<String>> {
        let how = scan_odometry_from(scan_odometry)?;
        fleetslam::io::lines::carmen_lines(&self.inner, laser_id, how, host).map_err(|e| LogFormatError::new_err(e.to_string()))
    }
    #[getter]
    fn scan_count(&self) -> usize {
        self.inner.scans.len()
    }
    #[getter]
    fn odometry_count(&self) -> usize {
        self.inner.odometry.len()
    }
    #[getter]
    fn detection_count(&self) -> usize {
        self.inner.detections.len()
    }
    #[getter]
    fn line_count(&self) -> usize {
        self.inner.line_count
    }
    /// Message type -> number of lines skipped.
    #[getter]
    fn skipped<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new_bound(py);
        for (k, v) in &self.inner.skipped {
            d.set_item(k, v)?;
        }
        Ok(d)
    }
    /// Stamps (s) of one laser's scans.
    fn scan_stamps<'py>(&self, py: Python<'py>, laser_id: u8) -> Bound<'py, PyArray1<f64>> {
        let v: Vec<f64> = self.inner.scans_of(laser_id).iter().map(|s| s.stamp_secs).collect();
        PyArray1::from_vec_bound(py, v)
    }
    /// The odometry pose (x, y, theta) at each of one laser's scans; scans without
    /// their own get it as `scan_odometry` says ("interpolate" or "latest").
    #[pyo3(signature = (laser_id, scan_odometry = "interpolate"))]
    fn scan_odometry<'py>(&self, py: Python<'py>, laser_id: u8, scan_odometry: &str) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let how = scan_odometry_from(scan_odometry)?;
        let scans = self.inner.scans_of(laser_id);
        let poses = self.inner.scan_odometry_by(&scans, how).map_err(|e| LogFormatError::new_err(e.to_string()))?;
        Ok(poses_array(py, &poses))
    }
    /// What a mapper gets of the scans of the config's `[input]` laser (its odometry
    /// choice and geometry overrides applied), as `Mapper.scan_records`.
    #[pyo3(signature = (config_toml = "", config_source = "config"))]
    fn scan_records<'py>(&self, py: Python<'py>, config_toml: &str, config_source: &str) -> PyResult<Bound<'py, PyDict>> {
        let config = Config::from_toml(config_toml, config_source).map_err(|e| ConfigError::new_err(e.to_string()))?;
        let records = fleetslam::input::scan_records(&self.inner, &config.input).map_err(input_err)?;
        records_dict(py, &records)
    }
    /// The log's ROBOTSEEN lines: (stamp, observed robot, (x, y, theta) of its centre
    /// in the observer's robot frame), in file order.
    fn detections(&self) -> Vec<(f64, String, (f64, f64, f64))> {
        self.inner
            .detections
            .iter()
            .map(|d| {
                (
                    d.stamp_secs,
                    d.observed.clone(),
                    (d.observed_in_observer.x, d.observed_in_observer.y, d.observed_in_observer.theta),
                )
            })
            .collect()
    }
}

/// Scan records as a dict of stamps (N,), odometry (N, 3), angle_min (N,),
/// angle_increment (N,), max_range (N,), robot_from_laser (N, 3) and ranges (a list
/// of N float32 arrays).
fn records_dict<'py>(py: Python<'py>, records: &[fleetslam::input::ScanRecord]) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new_bound(py);
    let column = |f: fn(&fleetslam::input::ScanRecord) -> f64| records.iter().map(f).collect::<Vec<f64>>();
    d.set_item("stamps", PyArray1::from_vec_bound(py, column(|r| r.stamp_secs)))?;
    d.set_item("odometry", poses_array(py, &records.iter().map(|r| r.odom).collect::<Vec<_>>()))?;
    d.set_item("angle_min", PyArray1::from_vec_bound(py, column(|r| r.scan.angle_min_rad)))?;
    d.set_item("angle_increment", PyArray1::from_vec_bound(py, column(|r| r.scan.angle_increment_rad)))?;
    d.set_item("max_range", PyArray1::from_vec_bound(py, column(|r| r.scan.max_range_m)))?;
    d.set_item("robot_from_laser", poses_array(py, &records.iter().map(|r| r.scan.robot_from_laser).collect::<Vec<_>>()))?;
    let ranges: Vec<Bound<'py, PyArray1<f32>>> =
        records.iter().map(|r| PyArray1::from_slice_bound(py, &r.scan.ranges_m)).collect();
    d.set_item("ranges", ranges)?;
    Ok(d)
}

fn scan_odometry_from(name: &str) -> PyResult<ScanOdometry> {
    match name {
        "interpolate" => Ok(ScanOdometry::Interpolate),
        "latest" => Ok(ScanOdometry::Latest),
        _ => Err(PyValueError::new_err(format!("scan_odometry must be \"interpolate\" or \"latest\", not {name:?}"))),
    }
}

pub(crate) fn poses_array<'py>(py: Python<'py>, poses: &[fleetslam::Pose2]) -> Bound<'py, PyArray2<f64>> {
    let flat: Vec<f64> = poses.iter().flat_map(|p| [p.x, p.y, p.theta]).collect();
    let a = PyArray1::from_vec_bound(py, flat);
    a.reshape([poses.len(), 3]).unwrap_or_else(|_| PyArray2::zeros_bound(py, [0, 3], false))
}

/// A grid as numpy: (log_odds (H, W) float32 with row 0 the lowest y and 0.0 for
/// unknown, resolution_m, (origin_x_m, origin_y_m)).
pub(crate) type DenseMap<'py> = (Bound<'py, PyArray2<f32>>, f64, (f64, f64));

pub(crate) fn dense_map<'py>(py: Python<'py>, grid: &fleetslam::grid::TiledGrid) -> PyResult<DenseMap<'py>> {
    let (data, w, h, (cx, cy)) = grid.to_dense();
    let res = grid.resolution_m();
    let a = PyArray1::from_vec_bound(py, data).reshape([h, w])?;
    Ok((a, res, (cx as f64 * res, cy as f64 * res)))
}

/// A finished map, read a band of rows at a time (`log_odds_rows`), so that a
/// building's map is never whole in memory outside its tiles. Cropped to the observed
/// cells: row 0 is the lowest y.
#[pyclass(frozen, name = "MapGrid")]
pub(crate) struct PyMapGrid {
    grid: fleetslam::grid::TiledGrid,
    lo: fleetslam::grid::Cell,
    width: usize,
    height: usize,
}

impl PyMapGrid {
    pub(crate) fn new(grid: fleetslam::grid::TiledGrid) -> Self {
        let (lo, width, height) = grid.observed_box().unwrap_or(((0, 0), 0, 0));
        PyMapGrid { grid, lo, width, height }
    }
}

#[pymethods]
impl PyMapGrid {
    /// (height, width) in cells.
    #[getter]
    fn shape(&self) -> (usize, usize) {
        (self.height, self.width)
    }

    #[getter]
    fn resolution_m(&self) -> f64 {
        self.grid.resolution_m()
    }

    /// World position (x, y) of cell (0, 0)'s lower left corner, in metres.
    #[getter]
    fn origin_xy(&self) -> (f64, f64) {
        let res = self.grid.resolution_m();
        (self.lo.0 as f64 * res, self.lo.1 as f64 * res)
    }

    /// Rows start..stop (clipped to the grid) as log-odds, (rows, width) float32, 0.0
    /// for unknown.
    fn log_odds_rows<'py>(&self, py: Python<'py>, start: usize, stop: usize) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let stop = stop.min(self.height);
        let start = start.min(stop);
        let data = py.allow_threads(|| self.grid.dense_rows(self.lo, self.width, start..stop));
        PyArray1::from_vec_bound(py, data).reshape([stop - start, self.width])
    }
}

/// Grid memory statistics as a dict.
pub(crate) fn grid_memory_dict<'py>(py: Python<'py>, m: &fleetslam::grid::GridMemory) -> PyResult<Bound<'py, PyDict>> {
    let g = PyDict::new_bound(py);
    g.set_item("tile_refs", m.tile_refs)?;
    g.set_item("unique_tiles", m.unique_tiles)?;
    g.set_item("shared_tiles", m.shared_tiles)?;
    g.set_item("tile_bytes", m.tile_bytes)?;
    g.set_item("slot_bytes", m.slot_bytes)?;
    Ok(g)
}

/// Parses a piece of a CARMEN log (whole lines; the first is line `first_line` of
/// `source`); a piece without scans is fine.
#[pyfunction]
#[pyo3(signature = (text, source = "piece", first_line = 1))]
fn parse_carmen_piece(text: &str, source: &str, first_line: usize) -> PyResult<PyCarmenLog> {
    let log = fleetslam::io::carmen::parse_carmen_piece(text, source, first_line)
        .map_err(|e| LogFormatError::new_err(e.to_string()))?;
    Ok(PyCarmenLog { inner: Arc::new(log) })
}

/// Reads a CARMEN log (.clf, .log, or their .gz forms).
#[pyfunction]
fn read_carmen(py: Python<'_>, path: PathBuf) -> PyResult<PyCarmenLog> {
    let log = py.allow_threads(|| read_carmen_log(&path)).map_err(|e| match e {
        fleetslam::io::carmen::ParseError::Io { .. } => pyo3::exceptions::PyOSError::new_err(e.to_string()),
        e => LogFormatError::new_err(e.to_string()),
    })?;
    Ok(PyCarmenLog { inner: Arc::new(log) })
}

fn poses_from_array(poses: &PyReadonlyArray2<'_, f64>, name: &str) -> PyResult<Vec<fleetslam::Pose2>> {
    let a = poses.as_array();
    if a.ncols() != 3 && a.nrows() > 0 {
        return Err(LogFormatError::new_err(format!("{name} must be (N, 3) (x, y, theta), got {:?}", a.shape())));
    }
    Ok(a.rows().into_iter().map(|r| fleetslam::Pose2 { x: r[0], y: r[1], theta: r[2] }).collect())
}

/// A CarmenLog from arrays (a ROS bag's scans and odometry, say): scans get no
/// odometry of their own, so the ODOM records are interpolated at their stamps (or,
/// with `[input] scan_odometry = "latest"`, the last one before each scan is held).
/// `scan_lines` / `odom_lines`: each record's 1-based position in the source's record
/// order (both, or neither: merged by stamp).
#[pyfunction]
#[pyo3(signature = (source, scan_stamps, ranges, angle_min, angle_increment, max_range, robot_from_laser,
                    odom_stamps, odom_poses, detection_stamps = None, detection_names = None, detection_poses = None,
                    scan_lines = None, odom_lines = None))]
#[allow(clippy::too_many_arguments)]
fn log_from_arrays(
    source: &str,
    scan_stamps: PyReadonlyArray1<'_, f64>,
    ranges: Vec<PyReadonlyArray1<'_, f32>>,
    angle_min: PyReadonlyArray1<'_, f64>,
    angle_increment: PyReadonlyArray1<'_, f64>,
    max_range: PyReadonlyArray1<'_, f64>,
    robot_from_laser: (f64, f64, f64),
    odom_stamps: PyReadonlyArray1<'_, f64>,
    odom_poses: PyReadonlyArray2<'_, f64>,
    detection_stamps: Option<PyReadonlyArray1<'_, f64>>,
    detection_names: Option<Vec<String>>,
    detection_poses: Option<PyReadonlyArray2<'_, f64>>,
    scan_lines: Option<Vec<usize>>,
    odom_lines: Option<Vec<usize>>,
) -> PyResult<PyCarmenLog> {
    let (x, y, theta) = robot_from_laser;
    let arrays = LogArrays {
        scan_stamps_secs: scan_stamps.as_array().to_vec(),
        ranges_m: ranges.iter().map(|r| r.as_array().to_vec()).collect(),
        angle_min_rad: angle_min.as_array().to_vec(),
        angle_increment_rad: angle_increment.as_array().to_vec(),
        max_range_m: max_range.as_array().to_vec(),
        robot_from_laser: fleetslam::Pose2 { x, y, theta },
        odom_stamps_secs: odom_stamps.as_array().to_vec(),
        odom_poses: poses_from_array(&odom_poses, "odom_poses")?,
        detection_stamps_secs: detection_stamps.map(|a| a.as_array().to_vec()).unwrap_or_default(),
        detection_names: detection_names.unwrap_or_default(),
        detection_poses: match detection_poses {
            Some(p) => poses_from_array(&p, "detection_poses")?,
            None => Vec::new(),
        },
        scan_lines: scan_lines.unwrap_or_default(),
        odom_lines: odom_lines.unwrap_or_default(),
    };
    let log = CarmenLog::from_arrays(source, arrays).map_err(|e| LogFormatError::new_err(e.to_string()))?;
    Ok(PyCarmenLog { inner: Arc::new(log) })
}

/// Single-robot SLAM over a log, driven in chunks by `step`.
#[pyclass(name = "Mapper")]
struct PyMapper {
    inner: SingleRobotMapper,
    /// The log's name, for errors.
    source: String,
}

#[pymethods]
impl PyMapper {
    #[new]
    #[pyo3(signature = (log, config_toml = "", config_source = "config"))]
    fn new(log: &PyCarmenLog, config_toml: &str, config_source: &str) -> PyResult<Self> {
        let config = Config::from_toml(config_toml, config_source).map_err(|e| ConfigError::new_err(e.to_string()))?;
        let source = log.inner.source.clone();
        let inner = guarded(&source, || SingleRobotMapper::new(&log.inner, config))?.map_err(to_py_err)?;
        Ok(PyMapper { inner, source })
    }

    /// Reads up to `max_scans` more scans (GIL released); returns how many.
    fn step(&mut self, py: Python<'_>, max_scans: usize) -> PyResult<usize> {
        let (inner, source) = (&mut self.inner, &self.source);
        py.allow_threads(|| guarded(source, || inner.step(max_scans)))
    }

    #[getter]
    fn done(&self) -> bool {
        self.inner.done()
    }

    /// Closes the loops of the best particle's path (GIL released; `[loops]`): the
    /// trajectory and the map are then the closed path's, until more scans are read.
    /// A dict of counts and seconds, or None when `[loops] enabled` is off.
    fn close_loops<'py>(&mut self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let (inner, source) = (&mut self.inner, &self.source);
        let Some(l) = py.allow_threads(|| guarded(source, || inner.close_loops()))? else { return Ok(None) };
        Ok(Some(loop_stats_dict(py, &l)?))
    }

    /// The run is over: drops every particle but the best, whose map and paths the
    /// outputs need (the others' grids are most of the memory).
    fn keep_best_particle(&mut self) {
        self.inner.keep_best_particle();
    }

    fn __len__(&self) -> usize {
        self.inner.len()
    }

    #[getter]
    fn config_toml(&self) -> String {
        self.inner.config().to_toml()
    }

    /// (stamps (N,), poses (N, 3)) of every scan read so far; poses are the best
    /// particle's (after `close_loops`, its closed path's), chained by the motion
    /// source between the scans it processed.
    fn trajectory<'py>(&self, py: Python<'py>) -> (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray2<f64>>) {
        let poses = self.inner.trajectory();
        let stamps: Vec<f64> = self.inner.records()[..poses.len()].iter().map(|r| r.stamp_secs).collect();
        (PyArray1::from_vec_bound(py, stamps), poses_array(py, &poses))
    }

    /// The motion source's poses (lodometry, or raw odometry) of every scan read so
    /// far, (N, 3).
    fn motion_poses<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        poses_array(py, self.inner.motion_poses())
    }

    /// What the filter and the front end get of each scan (the `[input]` overrides
    /// and odometry choice applied): a dict of stamps (N,), odometry (N, 3),
    /// angle_min (N,), angle_increment (N,), max_range (N,), robot_from_laser (N, 3)
    /// and ranges (a list of N float32 arrays).
    fn scan_records<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        records_dict(py, self.inner.records())
    }

    /// Indices of the scans on the best particle's path.
    fn used_indices<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<u64>> {
        let v: Vec<u64> = self.inner.used_indices().into_iter().map(|i| i as u64).collect();
        PyArray1::from_vec_bound(py, v)
    }

    /// Every particle's current pose, (N, 3).
    fn particle_poses<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        poses_array(py, &self.inner.particle_poses())
    }

    /// The best particle's map: (log_odds (H, W) float32 with row 0 the lowest y and
    /// 0.0 for unknown, resolution_m, (origin_x_m, origin_y_m)).
    fn map_log_odds<'py>(&self, py: Python<'py>) -> PyResult<DenseMap<'py>> {
        dense_map(py, &guarded(&self.source, || self.inner.best_map())?)
    }

    /// The best particle's map (loop-closed where loops were closed) as a `MapGrid`,
    /// read a band at a time.
    fn map_grid(&self) -> PyResult<PyMapGrid> {
        Ok(PyMapGrid::new(guarded(&self.source, || self.inner.best_map())?))
    }

    /// Counts, timings and grid memory.
    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.inner.stats();
        let d = PyDict::new_bound(py);
        d.set_item("scans_total", self.inner.len())?;
        d.set_item("scans_read", s.scans_read)?;
        d.set_item("scans_used", s.scans_used)?;
        d.set_item("resamples", s.resamples)?;
        d.set_item("refined_updates", s.refined_updates)?;
        d.set_item("effective_sample_size", self.inner.filter().stats.last_effective_sample_size)?;
        d.set_item("update_secs", PyArray1::from_vec_bound(py, s.update_secs))?;
        d.set_item("grid", grid_memory_dict(py, &self.inner.grid_memory())?)?;
        if let Some(l) = self.inner.lodometry_stats() {
            d.set_item("lodometry", lodometry_dict(py, &l)?)?;
        }
        Ok(d)
    }
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("LogFormatError", m.py().get_type_bound::<LogFormatError>())?;
    m.add("ConfigError", m.py().get_type_bound::<ConfigError>())?;
    m.add("InternalError", m.py().get_type_bound::<InternalError>())?;
    m.add_function(wrap_pyfunction!(default_config_toml, m)?)?;
    m.add_function(wrap_pyfunction!(resolve_config, m)?)?;
    m.add_function(wrap_pyfunction!(read_carmen, m)?)?;
    m.add_function(wrap_pyfunction!(parse_carmen_piece, m)?)?;
    m.add_function(wrap_pyfunction!(log_from_arrays, m)?)?;
    m.add_class::<PyCarmenLog>()?;
    m.add_class::<PyMapper>()?;
    m.add_class::<PyMapGrid>()?;
    team::register(m)?;
    sim::register(m)?;
    Ok(())
}

/// A front end's counts and times as a dict (run.json's `lodometry` block).
pub(crate) fn lodometry_dict<'py>(py: Python<'py>, l: &fleetslam::frontend::LodometryStats) -> PyResult<Bound<'py, PyDict>> {
    let f = PyDict::new_bound(py);
    f.set_item("scans", l.scans)?;
    f.set_item("matched", l.matched)?;
    f.set_item("fallback_gap", l.fallback_gap)?;
    f.set_item("fallback_few_points", l.fallback_few_points)?;
    f.set_item("fallback_poor_match", l.fallback_poor_match)?;
    f.set_item("no_odometry_predictions", l.no_odometry_predictions)?;
    f.set_item("retried_matches", l.retried_matches)?;
    f.set_item("map_resets", l.map_resets)?;
    f.set_item("keyscans_added", l.keyscans_added)?;
    f.set_item("map_rebuilds", l.map_rebuilds)?;
    f.set_item("match_secs", l.match_secs)?;
    f.set_item("map_secs", l.map_secs)?;
    f.set_item("total_secs", l.total_secs)?;
    f.set_item("ms_per_scan_mean", l.mean_push_secs() * 1e3)?;
    f.set_item("ms_per_scan_max", l.max_push_secs * 1e3)?;
    Ok(f)
}
