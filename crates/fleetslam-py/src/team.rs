//! Bindings of the team filter.

use crate::{
    dense_map, grid_memory_dict, guarded, input_err, loop_stats_dict, poses_array, ConfigError, DenseMap, PyCarmenLog, PyMapGrid,
};
use fleetslam::config::Config;
use fleetslam::team::{ClosedLoops, LoopJob, TeamError, TeamMapper, TeamRobotData, TeamSpec, Via};
use fleetslam::Pose2;
use numpy::{PyArray1, PyArray2};
use pyo3::create_exception;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use std::collections::BTreeMap;

/// A robot's causal and acausal paths (or poses), each (K, 3).
type PathPair<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>);
/// Stamps (N,) and poses (N, 3).
type StampedPoses<'py> = (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray2<f64>>);

create_exception!(_native, TeamDataError, PyValueError, "A team dataset that cannot be mapped; the message says why.");

fn team_err(e: TeamError) -> PyErr {
    match e {
        TeamError::Config(e) => ConfigError::new_err(e.to_string()),
        TeamError::Parse(e) => crate::LogFormatError::new_err(e.to_string()),
        e => TeamDataError::new_err(e.to_string()),
    }
}

/// The team filter over a team's logs, driven in chunks by `step`.
#[pyclass(name = "TeamMapper")]
pub(crate) struct PyTeamMapper {
    inner: TeamMapper,
    /// The team's robots and their logs, for errors.
    source: String,
}

#[pymethods]
impl PyTeamMapper {
    /// `robots`: (name, CarmenLog) pairs; `initial_poses`: name -> (x, y, theta).
    #[new]
    #[pyo3(signature = (robots, origin, robot_radius_m = 0.2, detector_sigma_xy_m = 0.03, detector_sigma_theta_rad = 0.02,
                        initial_poses = BTreeMap::new(), config_toml = "", config_source = "config", teammates_in_scans = false))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        robots: Vec<(String, PyRef<'_, PyCarmenLog>)>,
        origin: String,
        robot_radius_m: f64,
        detector_sigma_xy_m: f64,
        detector_sigma_theta_rad: f64,
        initial_poses: BTreeMap<String, (f64, f64, f64)>,
        config_toml: &str,
        config_source: &str,
        teammates_in_scans: bool,
    ) -> PyResult<Self> {
        let config = Config::from_toml(config_toml, config_source).map_err(|e| ConfigError::new_err(e.to_string()))?;
        let logs: Vec<(String, std::sync::Arc<fleetslam::io::carmen::CarmenLog>)> =
            robots.iter().map(|(n, l)| (n.clone(), l.inner.clone())).collect();
        let input = &config.input;
        let source = format!("team {}", logs.iter().map(|(n, l)| format!("{n} ({})", l.source)).collect::<Vec<_>>().join(", "));
        let data = py
            .allow_threads(|| {
                guarded(&source, || logs.iter().map(|(n, l)| TeamRobotData::from_log(n, l, input)).collect::<Result<Vec<_>, _>>())
            })?
            .map_err(input_err)?;
        let spec = spec(origin, robot_radius_m, detector_sigma_xy_m, detector_sigma_theta_rad, initial_poses, teammates_in_scans);
        let inner = guarded(&source, || TeamMapper::new(data, spec, config))?.map_err(team_err)?;
        Ok(PyTeamMapper { inner, source })
    }

    /// An incremental team filter for the robots `names` (a networked node): no data
    /// yet; feed it with `push_log`, in time batches (see the engine's
    /// `TeamMapper::incremental`), `end_robot` and `finish`.
    #[staticmethod]
    #[pyo3(signature = (names, origin, robot_radius_m = 0.2, detector_sigma_xy_m = 0.03, detector_sigma_theta_rad = 0.02,
                        initial_poses = BTreeMap::new(), config_toml = "", config_source = "config", has_odometry = true,
                        teammates_in_scans = false))]
    #[allow(clippy::too_many_arguments)]
    fn incremental(
        names: Vec<String>,
        origin: String,
        robot_radius_m: f64,
        detector_sigma_xy_m: f64,
        detector_sigma_theta_rad: f64,
        initial_poses: BTreeMap<String, (f64, f64, f64)>,
        config_toml: &str,
        config_source: &str,
        has_odometry: bool,
        teammates_in_scans: bool,
    ) -> PyResult<Self> {
        let config = Config::from_toml(config_toml, config_source).map_err(|e| ConfigError::new_err(e.to_string()))?;
        let source = format!("team {}", names.join(", "));
        let spec = spec(origin, robot_radius_m, detector_sigma_xy_m, detector_sigma_theta_rad, initial_poses, teammates_in_scans);
        let inner = TeamMapper::incremental(names, spec, config, has_odometry).map_err(team_err)?;
        Ok(PyTeamMapper { inner, source })
    }

    /// Pushes a piece of robot `robot`'s log (`parse_carmen_piece`); returns (scans,
    /// detections) pushed.
    fn push_log(&mut self, robot: usize, log: PyRef<'_, PyCarmenLog>) -> PyResult<(usize, usize)> {
        let source = format!("{}: {}", self.source, log.inner.source);
        guarded(&source, || self.inner.push_log(robot, &log.inner))?.map_err(team_err)
    }

    /// Robot `robot`'s data is complete.
    fn end_robot(&mut self, robot: usize) -> PyResult<()> {
        self.inner.end_robot(robot).map_err(team_err)
    }

    /// All data is in: the next steps drain the queues.
    fn finish(&mut self) {
        self.inner.finish()
    }

    #[getter]
    fn is_open(&self) -> bool {
        self.inner.is_open()
    }

    #[getter]
    fn events_waiting(&self) -> usize {
        self.inner.events_waiting()
    }

    /// Processes up to `max_work` events (scans and detections; once the data has
    /// ended, drain cycles) with the GIL released; returns how many events were read.
    fn step(&mut self, py: Python<'_>, max_work: usize) -> PyResult<usize> {
        let (inner, source) = (&mut self.inner, &self.source);
        py.allow_threads(|| guarded(source, || inner.step(max_work)))
    }

    /// The run is over: drops every particle but the best, whose map and paths the
    /// outputs need (the others' grids are most of the memory).
    fn keep_best_particle(&mut self) {
        self.inner.keep_best_particle();
    }

    /// Closes the loops of the whole team in one pose graph (GIL released; `[loops]`):
    /// the trajectories and the map are then the closed paths', until more events
    /// are read. A dict of edge counts by kind and seconds, or None when `[loops]
    /// enabled` is off.
    fn close_loops<'py>(&mut self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let (inner, source) = (&mut self.inner, &self.source);
        let Some(l) = py.allow_threads(|| guarded(source, || inner.close_loops()))? else { return Ok(None) };
        Ok(Some(loop_stats_dict(py, &l)?))
    }

    /// The team's loop closing as it stands, to solve away from the mapper (`LoopJob.run`
    /// releases the GIL: from a thread while `step` goes on) and then keep
    /// (`apply_loops`). None when `[loops] enabled` is off.
    fn loop_job(&self) -> PyResult<Option<PyLoopJob>> {
        let job = guarded(&self.source, || self.inner.loop_job())?;
        Ok(job.map(|job| PyLoopJob { updates: job.updates(), job: Some(job), closed: None, source: self.source.clone() }))
    }

    /// Keeps a loop job that has run: the trajectories, transforms and map are then its
    /// closed paths', carried on to the updates made since.
    fn apply_loops(&mut self, job: &mut PyLoopJob) -> PyResult<()> {
        let closed =
            job.closed.take().ok_or_else(|| PyValueError::new_err("this loop job has not run, or was applied already"))?;
        self.inner.apply_loops(closed).map_err(PyValueError::new_err)
    }

    #[getter]
    fn done(&self) -> bool {
        self.inner.done()
    }

    #[getter]
    fn event_count(&self) -> usize {
        self.inner.event_count()
    }

    #[getter]
    fn events_read(&self) -> usize {
        self.inner.events_read()
    }

    #[getter]
    fn config_toml(&self) -> String {
        self.inner.config().to_toml()
    }

    #[getter]
    fn robot_names(&self) -> Vec<String> {
        self.inner.robot_names()
    }

    #[getter]
    fn warnings(&self) -> Vec<String> {
        self.inner.warnings.clone()
    }

    /// Robot r's poses at every scan that entered the map: (stamps (N,), poses (N, 3)).
    fn trajectory<'py>(&self, py: Python<'py>, robot: usize) -> PyResult<StampedPoses<'py>> {
        self.check(robot)?;
        let t = self.inner.trajectory(robot);
        let stamps: Vec<f64> = t.iter().map(|x| x.1).collect();
        let poses: Vec<Pose2> = t.iter().map(|x| x.2).collect();
        Ok((PyArray1::from_vec_bound(py, stamps), poses_array(py, &poses)))
    }

    /// Robot r's `map -> odom` transform (x, y, theta) at its last scan in the map:
    /// pose in the map times its odometry pose inverted; None while not in the map.
    fn map_from_odom(&self, robot: usize) -> PyResult<Option<(f64, f64, f64)>> {
        self.check(robot)?;
        Ok(self.inner.map_from_odom(robot).map(|p| (p.x, p.y, p.theta)))
    }

    /// Robot r's causal and acausal instance paths on the best particle, each (K, 3)
    /// in the order driven (the acausal one runs back in time).
    fn instance_paths<'py>(&self, py: Python<'py>, robot: usize) -> PyResult<PathPair<'py>> {
        self.check(robot)?;
        let (c, a) = self.inner.instance_paths(robot);
        let poses = |v: fleetslam::team::InstancePath| v.into_iter().map(|x| x.1).collect::<Vec<_>>();
        Ok((poses_array(py, &poses(c)), poses_array(py, &poses(a))))
    }

    /// Every particle's current pose of robot r's causal and acausal instances, each
    /// (N, 3) ((0, 3) for an instance the robot does not have).
    fn particle_poses<'py>(&self, py: Python<'py>, robot: usize) -> PyResult<PathPair<'py>> {
        self.check(robot)?;
        let (c, a) = self.inner.particle_poses(robot);
        Ok((poses_array(py, &c), poses_array(py, &a)))
    }

    /// The best particle's map: (log_odds (H, W) float32, row 0 the lowest y, 0.0
    /// unknown; resolution_m; (origin_x_m, origin_y_m)).
    fn map_log_odds<'py>(&self, py: Python<'py>) -> PyResult<DenseMap<'py>> {
        dense_map(py, &guarded(&self.source, || self.inner.best_map())?)
    }

    /// The best particle's map (loop-closed where loops were closed) as a `MapGrid`,
    /// read a band at a time.
    fn map_grid(&self) -> PyResult<PyMapGrid> {
        Ok(PyMapGrid::new(guarded(&self.source, || self.inner.best_map())?))
    }

    /// Every ROBOTSEEN line and what became of it, as dicts.
    fn encounters<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let names = self.inner.robot_names();
        let out = PyList::empty_bound(py);
        for e in self.inner.encounters() {
            let d = PyDict::new_bound(py);
            d.set_item("stamp", e.stamp_secs)?;
            d.set_item("observer", &names[e.observer])?;
            d.set_item("observed", &e.observed_name)?;
            d.set_item("x", e.pose.x)?;
            d.set_item("y", e.pose.y)?;
            d.set_item("theta", e.pose.theta)?;
            d.set_item("line", e.line)?;
            d.set_item("instance", e.instance.map(|k| k.name()).unwrap_or(""))?;
            d.set_item("outcome", e.outcome.name())?;
            d.set_item("note", e.note.clone())?;
            out.append(d)?;
        }
        Ok(out)
    }

    /// One dict per robot: counts, how and when it joined, the scans in the map.
    fn reports<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let names = self.inner.robot_names();
        let out = PyList::empty_bound(py);
        for r in self.inner.reports() {
            let d = PyDict::new_bound(py);
            d.set_item("name", &r.name)?;
            d.set_item("scans", r.scans)?;
            d.set_item("scans_read", r.scans_read)?;
            d.set_item("kept", r.kept)?;
            d.set_item("updates", r.updates)?;
            d.set_item("updates_by_odometry", r.updates_by_odometry)?;
            d.set_item("first_stamp", r.first_stamp)?;
            d.set_item("last_stamp", r.last_stamp)?;
            d.set_item("joined", r.join.is_some())?;
            // The match of a join by overlap (None for any other join).
            let mut overlap_match = py.None().into_bound(py);
            let (at, by, via, encounter) = match &r.join {
                None => (None, None, None, None),
                Some(j) => match &j.via {
                    Via::Origin => (Some(j.stamp_secs), None, Some("origin"), None),
                    Via::Known => (Some(j.stamp_secs), None, Some("known"), None),
                    Via::Encounter { observer, instance, encounter } => {
                        (Some(j.stamp_secs), Some(names[*observer].clone()), Some(instance.name()), Some(*encounter))
                    }
                    Via::Overlap(o) => {
                        let m = PyDict::new_bound(py);
                        m.set_item("score", o.score)?;
                        m.set_item("quality", o.quality)?;
                        m.set_item("sigma_xy_m", o.sigma_xy_m)?;
                        m.set_item("sigma_theta_rad", o.sigma_theta_rad)?;
                        m.set_item("near", o.anchor.map(|(q, _, _)| names[q].clone()))?;
                        // The matched pose in the frame of that robot's nearest scan.
                        let z = o.anchor.map(|(_, _, z)| (z.x, z.y, z.theta));
                        m.set_item("in_near", z)?;
                        overlap_match = m.into_any();
                        (Some(j.stamp_secs), None, Some("overlap"), None)
                    }
                },
            };
            d.set_item("overlap_match", overlap_match)?;
            d.set_item("overlap_tries", r.overlap_tries)?;
            d.set_item("overlap_matches", r.overlap_matches)?;
            d.set_item("overlap_secs", r.overlap_secs)?;
            d.set_item("overlap_headings", r.overlap_headings)?;
            d.set_item("overlap_seen_through", r.overlap_seen_through)?;
            let check = match r.overlap_check {
                Some(c) => {
                    let m = PyDict::new_bound(py);
                    m.set_item("stamp", c.stamp_secs)?;
                    m.set_item("offset_m", c.offset_m)?;
                    m.set_item("offset_rad", c.offset_rad)?;
                    m.set_item("agrees", c.agrees)?;
                    m.into_any()
                }
                None => py.None().into_bound(py),
            };
            d.set_item("overlap_check", check)?;
            d.set_item("joined_at", at)?;
            d.set_item("joined_by", by)?;
            d.set_item("via", via)?;
            d.set_item("encounter", encounter)?;
            d.set_item("in_map", r.in_map)?;
            d.set_item("scans_in_map", r.in_map.map(|(a, b)| b + 1 - a).unwrap_or(0))?;
            out.append(d)?;
        }
        Ok(out)
    }

    /// Update timings: (secs (U,), backlog (U,)), and counts and grid memory.
    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new_bound(py);
        let t = self.inner.timings();
        d.set_item("update_secs", PyArray1::from_vec_bound(py, t.iter().map(|x| x.secs).collect()))?;
        d.set_item("backlog", PyArray1::from_vec_bound(py, t.iter().map(|x| x.backlog as u64).collect()))?;
        let f = &self.inner.filter().stats;
        d.set_item("updates", f.updates)?;
        d.set_item("resamples", f.resamples)?;
        d.set_item("refined_updates", f.refined_updates)?;
        d.set_item("effective_sample_size", f.last_effective_sample_size)?;
        d.set_item("particles", self.inner.filter().particles.len())?;
        d.set_item("grid", grid_memory_dict(py, &self.inner.grid_memory())?)?;
        if let Some(l) = self.inner.lodometry_stats() {
            d.set_item("lodometry", crate::lodometry_dict(py, &l)?)?;
        }
        Ok(d)
    }
}

fn spec(
    origin: String,
    robot_radius_m: f64,
    sigma_xy_m: f64,
    sigma_theta_rad: f64,
    initial_poses: BTreeMap<String, (f64, f64, f64)>,
    teammates_in_scans: bool,
) -> TeamSpec {
    TeamSpec {
        origin,
        robot_radius_m,
        detector_sigma_xy_m: sigma_xy_m,
        detector_sigma_theta_rad: sigma_theta_rad,
        initial_poses: initial_poses.into_iter().map(|(k, (x, y, t))| (k, Pose2::new(x, y, t))).collect(),
        teammates_in_scans,
    }
}

impl PyTeamMapper {
    fn check(&self, robot: usize) -> PyResult<()> {
        let n = self.inner.robot_names().len();
        if robot >= n {
            return Err(pyo3::exceptions::PyIndexError::new_err(format!("robot index {robot} out of range (team of {n})")));
        }
        Ok(())
    }
}

/// The team's loop closing at one moment (`TeamMapper.loop_job`).
#[pyclass(name = "LoopJob")]
pub(crate) struct PyLoopJob {
    job: Option<LoopJob>,
    closed: Option<ClosedLoops>,
    updates: usize,
    source: String,
}

#[pymethods]
impl PyLoopJob {
    /// How many filter updates the job covers.
    #[getter]
    fn updates(&self) -> usize {
        self.updates
    }

    /// Solves the job with the GIL released (once); the edge counts by kind and
    /// seconds, as `TeamMapper.close_loops`.
    fn run<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let job = self.job.take().ok_or_else(|| PyValueError::new_err("this loop job has run already"))?;
        let source = &self.source;
        let closed = py.allow_threads(|| guarded(source, || job.run()))?;
        let stats = loop_stats_dict(py, &closed.stats)?;
        self.closed = Some(closed);
        Ok(stats)
    }
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("TeamDataError", m.py().get_type_bound::<TeamDataError>())?;
    m.add_class::<PyTeamMapper>()?;
    m.add_class::<PyLoopJob>()?;
    Ok(())
}
