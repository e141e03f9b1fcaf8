//! Bindings of the simulator (`fleetslam::sim`): conversions and errors only.

// pyo3 0.22's #[pymethods] expand to `.into()` conversions clippy calls useless.
#![allow(clippy::useless_conversion)]

use crate::ConfigError;
use fleetslam::sim::{SimConfig, SimError, Simulation, World};
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2};
use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::PathBuf;

/// (stamps (N,), poses (N, 3)).
type StampedPoses<'py> = (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray2<f64>>);
/// (values (H, W), resolution_m, (origin_x_m, origin_y_m)).
type GridArrays<'py> = (Bound<'py, PyArray2<f32>>, f64, (f64, f64));

fn to_py_err(e: SimError) -> PyErr {
    match e {
        SimError::Config(e) => ConfigError::new_err(e.to_string()),
        SimError::Io { .. } => PyOSError::new_err(e.to_string()),
        // A world that cannot be used, or a team that does not fit in it: the input's fault.
        e @ (SimError::World(_) | SimError::Setup(_)) => ConfigError::new_err(e.to_string()),
    }
}

/// The simulator's default config, as TOML.
#[pyfunction]
fn default_sim_config_toml() -> String {
    SimConfig::default().to_toml()
}

/// A team simulation, driven in chunks by `step`.
#[pyclass(name = "Simulation")]
struct PySimulation {
    inner: Simulation,
}

#[pymethods]
impl PySimulation {
    /// `world`: None for a floor plan generated from the seed, or (occupied (H, W)
    /// uint8 with row 0 the lowest y, resolution_m, (origin_x_m, origin_y_m)).
    #[new]
    #[pyo3(signature = (config_toml = "", config_source = "config", world = None, world_source = None, seed = None, robots = None, duration_s = None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        config_toml: &str,
        config_source: &str,
        world: Option<(PyReadonlyArray2<'_, u8>, f64, (f64, f64))>,
        world_source: Option<String>,
        seed: Option<u64>,
        robots: Option<usize>,
        duration_s: Option<f64>,
    ) -> PyResult<Self> {
        let mut config = SimConfig::from_toml(config_toml, config_source).map_err(|e| ConfigError::new_err(e.to_string()))?;
        if let Some(s) = seed {
            config.sim.seed = s;
        }
        if let Some(n) = robots {
            config.sim.robots = n;
        }
        if let Some(d) = duration_s {
            config.sim.duration_s = d;
        }
        if let Some(s) = world_source {
            config.world.source = s;
        }
        let world = match world {
            None => None,
            Some((cells, resolution_m, origin)) => {
                let a = cells.as_array();
                let (h, w) = (a.shape()[0], a.shape()[1]);
                let cells: Vec<bool> = a.iter().map(|&v| v != 0).collect();
                Some(World::from_occupancy(w, h, cells, resolution_m, origin).map_err(|e| ConfigError::new_err(e.to_string()))?)
            }
        };
        let inner = Simulation::new(config, world).map_err(to_py_err)?;
        Ok(PySimulation { inner })
    }

    /// Runs up to `max_steps` more steps (GIL released); returns how many ran.
    fn step(&mut self, py: Python<'_>, max_steps: u64) -> PyResult<u64> {
        let inner = &mut self.inner;
        py.allow_threads(|| inner.run(max_steps)).map_err(to_py_err)
    }

    /// Sends the logs to DIR/<robot>.clf.
    fn open_logs(&mut self, dir: PathBuf) -> PyResult<()> {
        self.inner.open_logs(&dir).map_err(to_py_err)
    }

    /// Writes what is pending and flushes the logs.
    fn finish(&mut self) -> PyResult<()> {
        self.inner.finish().map_err(to_py_err)
    }

    /// The log text not yet written to files (all of it when no files are open).
    fn take_log(&mut self, robot: usize) -> PyResult<String> {
        if robot >= self.inner.names().len() {
            return Err(PyValueError::new_err(format!("no robot {robot}")));
        }
        Ok(self.inner.take_log(robot))
    }

    #[getter]
    fn done(&self) -> bool {
        self.inner.done()
    }
    #[getter]
    fn total_steps(&self) -> u64 {
        self.inner.total_steps()
    }
    #[getter]
    fn steps_done(&self) -> u64 {
        self.inner.steps_done()
    }
    #[getter]
    fn step_hz(&self) -> f64 {
        self.inner.step_hz()
    }
    /// The resolved config, with the start poses used (for sim.toml).
    #[getter]
    fn config_toml(&self) -> String {
        self.inner.config().to_toml()
    }
    #[getter]
    fn names(&self) -> Vec<String> {
        self.inner.names()
    }
    /// Each robot's start site under the default placement (pairs share one), or None.
    #[getter]
    fn groups(&self) -> Vec<Option<usize>> {
        self.inner.groups().to_vec()
    }

    fn team_toml(&self) -> String {
        self.inner.team_toml()
    }

    /// (stamps (N,), true poses (N, 3) in the world frame) at one robot's scans.
    fn truth<'py>(&self, py: Python<'py>, robot: usize) -> PyResult<StampedPoses<'py>> {
        if robot >= self.inner.names().len() {
            return Err(PyValueError::new_err(format!("no robot {robot}")));
        }
        let t = self.inner.truth(robot);
        let stamps: Vec<f64> = t.iter().map(|(s, _)| *s).collect();
        let flat: Vec<f64> = t.iter().flat_map(|(_, p)| [p.x, p.y, p.theta]).collect();
        let poses = PyArray1::from_vec_bound(py, flat).reshape([t.len(), 3])?;
        Ok((PyArray1::from_vec_bound(py, stamps), poses))
    }

    /// (prob (H, W) float32 with row 0 the lowest y, NaN where no robot can see;
    /// resolution_m; (origin_x_m, origin_y_m)).
    fn truth_map<'py>(&self, py: Python<'py>) -> PyResult<GridArrays<'py>> {
        let (prob, w, h, res, origin) = self.inner.truth_map();
        Ok((PyArray1::from_vec_bound(py, prob).reshape([h, w])?, res, origin))
    }

    /// Every ROBOTSEEN written: (stamp, observer, observed).
    fn encounters(&self) -> Vec<(f64, String, String)> {
        let names = self.inner.names();
        self.inner.encounters().iter().map(|e| (e.stamp_secs, names[e.observer].clone(), names[e.observed].clone())).collect()
    }

    /// Per robot: distance driven (m), steps blocked.
    fn robot_stats<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
        self.inner
            .robot_stats()
            .iter()
            .map(|&(d, b)| {
                let r = PyDict::new_bound(py);
                r.set_item("distance_m", d)?;
                r.set_item("blocked_steps", b)?;
                Ok(r)
            })
            .collect()
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(default_sim_config_toml, m)?)?;
    m.add_class::<PySimulation>()?;
    Ok(())
}
