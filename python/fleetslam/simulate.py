"""The team simulator behind `fleetslam simulate`: writes a team dataset folder.

The folder follows the team formats: ``DIR/robot0.clf ...`` (ODOM, ROBOTLASER1 and
ROBOTSEEN lines on one clock), ``DIR/team.toml``, ``DIR/truth/<robot>.tum`` (the true
pose at every scan), ``DIR/truth/map.pgm`` + ``map.yaml``, and ``DIR/sim.toml``, the
complete simulator config used (with the start poses it chose), written first.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Tuple, Union

import numpy as np

from fleetslam import _native
from fleetslam.io import FormatError, read_map, write_map, write_tum
from fleetslam.io.mapfiles import read_image
from fleetslam.pipeline import progress_bar

#: Steps handed to the engine per call (10 simulated seconds at 20 Hz): a smooth
#: progress bar and a prompt Ctrl-C.
CHUNK_STEPS = 200

#: Grid cell size of a world read from a plain image (no YAML beside it).
IMAGE_RESOLUTION_M = 0.05

PathLike = Union[str, Path]


@dataclass
class SimulationResult:
    outdir: Path
    robots: List[str]
    scans: Dict[str, int]
    detections: int
    #: First ROBOTSEEN between robots of different start sites (pairs), in seconds
    #: of the logs' clock; None when there was none or the starts were given.
    first_cross_encounter_s: Optional[float]
    simulated_secs: float
    wall_secs: float
    outputs: List[str] = field(default_factory=list)
    interrupted: bool = False


def default_sim_config_toml() -> str:
    return _native.default_sim_config_toml()


def load_world(path: PathLike, resolution_m: float = IMAGE_RESOLUTION_M) -> Tuple[np.ndarray, float, Tuple[float, float]]:
    """A world from a map file: ``(occupied (H, W) uint8 with row 0 the lowest y,
    resolution_m, origin_xy)``. A map_server YAML (PGM or PNG image) gives its own
    resolution and origin; a plain PNG is dark = wall at ``resolution_m`` with the
    origin at (0, 0). Unknown cells count as walls."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in (".yaml", ".yml"):
        prob, res, origin = read_map(path)
        with np.errstate(invalid="ignore"):
            occupied = ~(prob < 0.5)  # NaN (unknown) -> occupied
        return np.ascontiguousarray(occupied, dtype=np.uint8), res, origin
    if suffix == ".png":
        value, alpha = read_image(path, raw=False)  # grey and alpha on 0..255
        occupied = value < 127.5
        if alpha is not None:
            occupied |= alpha <= 0.0
        return np.ascontiguousarray(occupied[::-1], dtype=np.uint8), float(resolution_m), (0.0, 0.0)
    raise FormatError(path, f"a world is a map_server .yaml or a .png image, not {suffix or 'a file without a suffix'}")


def simulate_team(
    outdir: PathLike,
    *,
    world: Optional[PathLike] = None,
    robots: Optional[int] = None,
    duration_s: Optional[float] = None,
    seed: Optional[int] = None,
    config: Optional[PathLike] = None,
    progress: bool = True,
) -> SimulationResult:
    """Simulates a team and writes its dataset into `outdir`.

    `world`: None for a floor plan generated from the seed, or a map file (see
    :func:`load_world`). `robots` (default 4), `duration_s` (default 600) and `seed`
    override the `config` TOML file, which overrides the defaults
    (:func:`default_sim_config_toml`). Raises ``ConfigError`` for a bad config,
    ``ValueError`` for a bad world or start, ``OSError`` for files.
    """
    t_start = time.perf_counter()
    outdir = Path(outdir)
    config_text, config_source = "", "defaults"
    if config is not None:
        try:
            config_text = Path(config).read_text(encoding="utf-8")
        except OSError as e:
            raise _native.ConfigError(f"{config}: cannot read the config: {e.strerror or e}") from None
        except UnicodeDecodeError:
            raise _native.ConfigError(f"{config}: not a UTF-8 text file") from None
        config_source = str(config)

    # Set up: the world, the robots and their starts.
    world_arg = None
    if world is not None:
        resolution = _image_resolution(config_text)
        world_arg = load_world(world, resolution)
    sim = _native.Simulation(
        config_text,
        config_source,
        world=world_arg,
        world_source=None if world is None else str(world),
        seed=seed,
        robots=robots,
        duration_s=duration_s,
    )

    # The config goes first, so it is there whatever happens next.
    outdir.mkdir(parents=True, exist_ok=True)
    (outdir / "sim.toml").write_text(sim.config_toml, encoding="utf-8")
    sim.open_logs(outdir)

    # Run in chunks (GIL released in the engine), so progress shows and Ctrl-C works.
    interrupted = False
    hz = sim.step_hz
    bar = progress_bar(round((sim.total_steps - 1) / hz, 3), progress, "simulate", unit="sim s")
    try:
        while not sim.done:
            ran = sim.step(CHUNK_STEPS)
            bar.update(round(ran / hz, 3))
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
        sim.finish()

    # Truth: poses at every scan, the map; the team file.
    names = sim.names
    scans = {}
    for i, name in enumerate(names):
        stamps, poses = sim.truth(i)
        write_tum(outdir / "truth" / f"{name}.tum", stamps, poses)
        scans[name] = int(len(stamps))
    prob, resolution_m, origin_xy = sim.truth_map()
    write_map(outdir / "truth" / "map", prob, resolution_m, origin_xy)
    (outdir / "team.toml").write_text(sim.team_toml(), encoding="utf-8")

    encounters = sim.encounters()
    groups = dict(zip(names, sim.groups))
    cross = [
        t for t, a, b in encounters
        if groups[a] is not None and groups[b] is not None and groups[a] != groups[b]
    ]
    outputs = [f"{n}.clf" for n in names] + ["team.toml", "sim.toml"]
    outputs += [f"truth/{n}.tum" for n in names] + ["truth/map.pgm", "truth/map.yaml"]
    return SimulationResult(
        outdir=outdir,
        robots=list(names),
        scans=scans,
        detections=len(encounters),
        first_cross_encounter_s=min(cross) if cross else None,
        simulated_secs=max(0, sim.steps_done - 1) / hz,
        wall_secs=time.perf_counter() - t_start,
        outputs=outputs,
        interrupted=interrupted,
    )


def _image_resolution(config_text: str) -> float:
    """`[world] resolution_m` of a config text (the cell size of a plain image world)."""
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib
    try:
        value = tomllib.loads(config_text).get("world", {}).get("resolution_m", IMAGE_RESOLUTION_M)
    except tomllib.TOMLDecodeError:
        return IMAGE_RESOLUTION_M  # the engine reports the config's error
    return float(value) if isinstance(value, (int, float)) and math.isfinite(value) and value > 0 else IMAGE_RESOLUTION_M


__all__ = ["simulate_team", "load_world", "default_sim_config_toml", "SimulationResult"]
