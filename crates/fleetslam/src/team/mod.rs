//! The team filter: robots join the map at encounters, and virtual (acausal) robots
//! drive back through the data recorded before the join (paper, sections III-B to
//! III-H; Fig. 5 and Fig. 7).
//!
//! Every robot's scans go through its own front end (lodometry or odometry) and
//! decimation as they arrive, and the kept ones are queued. Mapping starts with the
//! origin robot. An encounter (a ROBOTSEEN line) is attached to the observer's first
//! kept scan at or after it, and fires when an instance of the observer reaches that
//! scan, forwards (causal) or backwards (acausal). If the observed robot is not in the
//! map yet, it joins there: its pose in each particle is the observer's pose composed
//! with the measurement (eq. 6 and 8), and in virtual mode it gets two instances, a
//! causal one that goes on through the scans after the encounter and an acausal one
//! that goes back through the scans before it with the time-reversed action model.
//! Encounters popped by acausal instances join further robots (Fig. 8).
//!
//! Each arriving kept scan of a joined robot triggers one causal and one acausal
//! update of that robot, so old and new data are processed at the same rate and the
//! cost of one arrival is bounded (section III-H) whatever the backlog; when the data
//! ends, the queues drain at the same pace.
//!
//! Impoverishment (section III-B): resampling driven by moving robots copies whole
//! particles, so a robot standing still keeps ever fewer distinct pose hypotheses.
//! Resampling happens only when the effective sample size is low, and a robot that
//! stands still still gets one update per `[team] stationary_update_s` of its data:
//! the action model's floor noise re-spreads its hypotheses and its own scans weigh
//! them again.
//!
//! The files, by type: `mod.rs` (the mapper: events in, the filter's updates, the
//! joins' bookkeeping, `step` over a `Phase`), `queue.rs` (the ordered multi-queue
//! that merges the robots' streams), `robot.rs` (Fig. 7's queues and cursors),
//! `front_ends.rs` (the front ends run ahead beside the filter), `encounter.rs`
//! (encounters and joins), `closing.rs` (the team back end), `report.rs` (paths,
//! trajectories, maps and reports out), `spec.rs` (the team's spec, data and errors).

use crate::config::{Config, ConfigError, InputConfig, MotionSource, SensorConfig, TeamConfig, TeamMode};
use crate::filter::particles::{mask_near, Teammates};
use crate::filter::rng::{mix64, stream};
use crate::filter::{DrawnMap, Motion, ParticleFilter, PathNode};
use crate::frontend::{Lodometry, LodometryConfig, LodometryStats};
use crate::geometry::Pose2;
use crate::grid::{GridMemory, TiledGrid};
use crate::input::{chain_by_motion, odometry_moves, records_of, scan_records, InputError, ScanRecord};
use crate::io::carmen::{CarmenLog, ParseError, RobotSeen};
use crate::models::scan::detection_discs;
use crate::models::{integrate_scan, PreparedScan};
use rand::Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;
use std::collections::{BTreeMap, VecDeque};
use std::time::Instant;

mod closing;
mod encounter;
mod front_ends;
mod overlap;
mod queue;
mod report;
mod robot;
mod spec;
use closing::prepare_taken;
pub use closing::{ClosedLoops, LoopJob};
pub use encounter::{Encounter, InstanceKind, JoinInfo, Outcome, Via};
use front_ends::{front_end_pose, FrontEndAhead};
pub use overlap::{OverlapCheck, OverlapJoin};
use overlap::{OverlapMap, OverlapState};
pub use queue::{Key, Kind, OrderedMultiQueue, Stamp};
pub use report::{RobotReport, UpdateTiming};
use robot::{Cursor, LoggedUpdate, Robot};
pub use spec::{TeamError, TeamRobotData, TeamSpec};

/// (scan index, pose) along one instance's path, in the order it was driven.
pub type InstancePath = Vec<(u32, Pose2)>;

#[derive(Clone, Copy, Debug)]
enum Event {
    Detection { robot: usize, encounter: usize },
    Scan { robot: usize, index: usize },
}

impl From<Key> for Event {
    fn from(k: Key) -> Self {
        match k.kind {
            Kind::Detection => Event::Detection { robot: k.robot, encounter: k.index },
            Kind::Scan => Event::Scan { robot: k.robot, index: k.index },
        }
    }
}

pub struct TeamMapper {
    config: Config,
    spec: TeamSpec,
    robots: Vec<Robot>,
    encounters: Vec<Encounter>,
    events: Vec<Event>,
    /// Events pushed since the last step, each robot's in its file order: merged by
    /// time and appended to `events` by the next step.
    pushed: OrderedMultiQueue,
    /// More data may be pushed (an incremental mapper before `finish`).
    open: bool,
    next_event: usize,
    phase: Phase,
    filter: ParticleFilter,
    /// Known mode: world (team.toml frame) to map frame, fixed by the origin's start.
    map_from_world: Option<Pose2>,
    timings: Vec<UpdateTiming>,
    /// Every filter update in order, to draw the best particle's map anew.
    update_log: Vec<LoggedUpdate>,
    /// The best particle's map as drawn last.
    drawn: std::sync::Mutex<Option<DrawnMap>>,
    /// Joins waiting for the observed robot's scans around their encounter.
    deferred: Vec<(usize, InstanceKind, usize)>,
    /// The last loop closing applied (`apply_loops`); the filter may have gone on.
    closed: Option<ClosedLoops>,
    /// The map as the overlap joins search it (`overlap.rs`), once built.
    overlap_map: Option<OverlapMap>,
    /// The map's wall directions, summed over the scans the filter took while some
    /// robot was out of the map (`overlap.rs`).
    overlap_directions: Vec<f64>,
    pub warnings: Vec<String>,
}

/// Where the mapper is (`step`): reading events (more may be pushed while `open`),
/// draining the queues once all data is in, or done.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    Reading,
    Draining,
    Done,
}

/// Stream keys for join noise, far from the filter's step counter.
const JOIN_KEY: u64 = 0x4A4F_494E_0000_0000;

impl TeamMapper {
    pub fn new(data: Vec<TeamRobotData>, spec: TeamSpec, config: Config) -> Result<Self, TeamError> {
        let names: Vec<String> = data.iter().map(|d| d.name.clone()).collect();
        let mut mapper = Self::incremental(names, spec, config, true)?;
        if let Some(d) = data.iter().find(|d| d.records.is_empty()) {
            return Err(TeamError::NoScans(d.name.clone()));
        }
        for (r, d) in data.into_iter().enumerate() {
            mapper.robots[r].has_odometry = odometry_moves(&d.records);
            mapper.robots[r].records.reserve(d.records.len());
            for rec in d.records {
                mapper.push_scan(r, rec)?;
            }
            for seen in d.detections {
                mapper.push_detection(r, seen, &d.source)?;
            }
        }
        mapper.finish();
        mapper.merge_pushed();
        Ok(mapper)
    }

    /// A team filter fed piece by piece (a networked node): a fixed team of robots
    /// with no data yet. Push each robot's scans and detections with `push_scan` /
    /// `push_detection` (or `push_log`); the events pushed between two steps form a
    /// batch, merged by time with each robot's events in its file order (`queue.rs`),
    /// as the complete logs would be. Batches must come in time order (every event of
    /// a batch after every event of the batches before), and each robot's data in its
    /// file order; then the filter sees the events in the order `new` gives them,
    /// and with the same config reaches the same map. `end_robot` marks a robot's
    /// data complete, `finish` all of it (then the queues drain). `has_odometry`:
    /// whether the records carry odometry (a complete log says it by moving).
    pub fn incremental(names: Vec<String>, spec: TeamSpec, config: Config, has_odometry: bool) -> Result<Self, TeamError> {
        config.validate("config")?;
        if names.is_empty() {
            return Err(TeamError::NoRobots);
        }
        for (i, n) in names.iter().enumerate() {
            if names[..i].contains(n) {
                return Err(TeamError::DuplicateRobot(n.clone()));
            }
        }
        if !names.contains(&spec.origin) {
            return Err(TeamError::UnknownOrigin(spec.origin.clone(), names.join(", ")));
        }
        if config.team.mode == TeamMode::Known {
            let missing: Vec<&str> = names.iter().filter(|n| !spec.initial_poses.contains_key(*n)).map(|n| n.as_str()).collect();
            if !missing.is_empty() {
                return Err(TeamError::MissingInitialPoses(missing.join(", ")));
            }
        }
        let pushed = OrderedMultiQueue::new(names.len());
        let robots = names.into_iter().map(|n| Robot::new(n, &config, has_odometry)).collect();
        let filter = ParticleFilter::new(&config);
        Ok(TeamMapper {
            events: Vec::new(),
            pushed,
            open: true,
            config,
            spec,
            robots,
            encounters: Vec::new(),
            next_event: 0,
            phase: Phase::Reading,
            filter,
            map_from_world: None,
            timings: Vec::new(),
            update_log: Vec::new(),
            drawn: std::sync::Mutex::new(None),
            deferred: Vec::new(),
            closed: None,
            overlap_map: None,
            overlap_directions: Vec::new(),
            warnings: Vec::new(),
        })
    }

    fn robot_mut(&mut self, r: usize) -> Result<&mut Robot, TeamError> {
        let n = self.robots.len();
        let robot = self.robots.get_mut(r).ok_or(TeamError::NoSuchRobot(r, n))?;
        if robot.total_scans.is_some() {
            return Err(TeamError::RobotEnded(robot.name.clone()));
        }
        Ok(robot)
    }

    /// Robot r's next scan (in its file order).
    pub fn push_scan(&mut self, r: usize, record: ScanRecord) -> Result<(), TeamError> {
        let robot = self.robot_mut(r)?;
        let i = robot.records.len();
        let stamp = record.stamp_secs;
        robot.records.push(record);
        self.pushed.push(Key { stamp: Stamp(stamp), kind: Kind::Scan, robot: r, index: i });
        Ok(())
    }

    /// Robot r's next ROBOTSEEN line; `source` names its log in notes. One that names
    /// no robot of the team, or the observer itself, is recorded with a warning and
    /// not used.
    pub fn push_detection(&mut self, r: usize, seen: RobotSeen, source: &str) -> Result<(), TeamError> {
        let robot = self.robot_mut(r)?;
        let key = ((r as u64) << 32) | robot.detection_count as u64;
        robot.detection_count += 1;
        let observed = self.robots.iter().position(|x| x.name == seen.observed);
        let e = self.encounters.len();
        let note = if observed.is_none() {
            Some(format!("{source}: line {}: ROBOTSEEN names {:?}, which is not a robot of the team", seen.line, seen.observed))
        } else if observed == Some(r) {
            Some(format!("{source}: line {}: ROBOTSEEN names the observer itself", seen.line))
        } else {
            None
        };
        match &note {
            Some(n) => self.warnings.push(n.clone()),
            None => self.pushed.push(Key { stamp: Stamp(seen.stamp_secs), kind: Kind::Detection, robot: r, index: e }),
        }
        self.encounters.push(Encounter {
            stamp_secs: seen.stamp_secs,
            observer: r,
            observed: observed.filter(|&q| q != r),
            observed_name: seen.observed,
            pose: seen.observed_in_observer,
            line: seen.line,
            key,
            instance: None,
            outcome: Outcome::Unused,
            note,
        });
        Ok(())
    }

    /// A piece of robot r's log (see `parse_carmen_piece`): its scans of the
    /// configured laser, with their odometry, and its detections. Returns (scans,
    /// detections) pushed.
    pub fn push_log(&mut self, r: usize, log: &CarmenLog) -> Result<(usize, usize), TeamError> {
        self.robot_mut(r)?;
        let scans = log.scans_of(self.config.input.laser_id);
        let records = records_of(log, &scans, &self.config.input)?;
        let n = records.len();
        for record in records {
            self.push_scan(r, record)?;
        }
        for seen in &log.detections {
            self.push_detection(r, seen.clone(), &log.source)?;
        }
        Ok((n, log.detections.len()))
    }

    /// Robot r's data is complete: what it pushed is all there is.
    pub fn end_robot(&mut self, r: usize) -> Result<(), TeamError> {
        let robot = self.robot_mut(r)?;
        robot.total_scans = Some(robot.records.len());
        Ok(())
    }

    /// All data is in: every robot ends, and once the pushed events are processed the
    /// queues drain.
    pub fn finish(&mut self) {
        for robot in &mut self.robots {
            robot.total_scans.get_or_insert(robot.records.len());
        }
        self.open = false;
    }

    /// Whether more data may be pushed.
    pub fn is_open(&self) -> bool {
        self.open
    }

    /// Events pushed and not yet processed.
    pub fn events_waiting(&self) -> usize {
        self.events.len() - self.next_event + self.pushed.len()
    }

    /// The pushed batch merged by time (each robot's events in its file order, see
    /// `queue.rs`), after the events before.
    fn merge_pushed(&mut self) {
        self.events.extend(self.pushed.drain().map(Event::from));
    }

    pub fn config(&self) -> &Config {
        &self.config
    }

    pub fn spec(&self) -> &TeamSpec {
        &self.spec
    }

    pub fn done(&self) -> bool {
        self.phase == Phase::Done
    }

    /// Events (scans and detections) in all (so far, for an incremental mapper).
    pub fn event_count(&self) -> usize {
        self.events.len() + self.pushed.len()
    }

    pub fn events_read(&self) -> usize {
        self.next_event
    }

    /// Processes up to `max_work` events (or, once the data has ended, drain cycles);
    /// returns how many events were read.
    /// An incremental mapper stops at the end of what was pushed until `finish`.
    pub fn step(&mut self, max_work: usize) -> usize {
        self.merge_pushed();
        let start = self.next_event;
        let end = (start + max_work).min(self.events.len());
        if self.config.filter.parallel && self.config.input.motion == MotionSource::Lodometry && start < end {
            self.read_beside_front_ends(end);
        }
        for _ in (self.next_event - start)..max_work {
            if self.next_event < self.events.len() {
                self.read_event();
                continue;
            }
            match self.phase {
                Phase::Reading if self.open => break,
                Phase::Reading => {
                    self.end_of_data();
                    self.phase = Phase::Draining;
                    self.drain_cycle();
                }
                Phase::Draining => self.drain_cycle(),
                Phase::Done => break,
            }
        }
        self.next_event - start
    }

    /// One cycle of the drain: every joined robot one causal and one acausal update;
    /// done when none is left.
    fn drain_cycle(&mut self) {
        let mut progress = false;
        for r in 0..self.robots.len() {
            progress |= self.causal_step(r);
            progress |= self.acausal_step(r);
        }
        if !progress {
            self.phase = Phase::Done;
        }
    }

    /// Reads the next event.
    fn read_event(&mut self) {
        let event = self.events[self.next_event];
        self.next_event += 1;
        match event {
            Event::Detection { robot, encounter } => {
                let e = &self.encounters[encounter];
                self.robots[robot].recent_seen.push_back((e.stamp_secs, e.pose));
                self.robots[robot].pending.push_back(encounter);
            }
            Event::Scan { robot, index } => self.on_scan(robot, index),
        }
    }

    /// One scan arrives: front end, decimation, queue, and (when its robot is in the
    /// map) one causal and one acausal update of that robot.
    fn on_scan(&mut self, r: usize, i: usize) {
        let sensor = &self.config.sensor;
        let team = &self.config.team;
        let team_of_one = self.robots.len() == 1;
        let robot = &mut self.robots[r];
        let record = &robot.records[i];
        // The robots this one saw lately.
        let stamp = record.stamp_secs;
        while robot.recent_seen.front().is_some_and(|&(t, _)| t < stamp - team.detection_mask_s) {
            robot.recent_seen.pop_front();
        }
        let (pose, discs) = match robot.ahead.front() {
            Some(a) if a.0 == i => robot.ahead.pop_front().map(|(_, pose, discs)| (pose, discs)).unwrap_or_default(),
            _ => {
                let discs = detection_discs(&robot.recent_seen, stamp, team, self.spec.robot_radius_m);
                // (Beside the filter, the front ends are out of the robots: every
                // scan read then finds its pose computed ahead.)
                debug_assert!(
                    robot.front_end.is_some() || self.config.input.motion == MotionSource::Odometry,
                    "scan {i} of robot {r} has no front end"
                );
                let pose = match &mut robot.front_end {
                    Some(front_end) => front_end_pose(front_end, record, &discs, sensor, robot.has_odometry),
                    None => record.odom,
                };
                (pose, discs)
            }
        };
        robot.stamps.push(record.stamp_secs);
        robot.motion_poses.push(pose);
        if let Some(&last) = robot.kept.last() {
            let increment = robot.motion_poses[last].between(&pose);
            // A robot standing still gets its updates while teammates move; a team
            // of one decimates as one robot does.
            let stationary_s = if team_of_one { 0.0 } else { team.stationary_update_s };
            if !self.config.decimation.keeps(&increment, record.stamp_secs - robot.stamps[last], stationary_s) {
                return;
            }
        }
        let p = self.keep(r, i);
        self.robots[r].kept_masks[p] = discs;
        if !self.deferred.is_empty() {
            self.retry_deferred(false);
        }
        let robot = &self.robots[r];

        if robot.join.is_none() {
            match self.config.team.mode {
                TeamMode::Known => self.join_known(r, p),
                TeamMode::Join | TeamMode::Virtual if robot.name == self.spec.origin => self.join_origin(r, p),
                _ if self.overlap_due(r, p) => self.try_overlap(r, p),
                _ => {}
            }
        }
        if self.robots[r].join.is_some() {
            self.causal_step(r);
            self.acausal_step(r);
        }
    }

    /// Queues scan i of robot r (a scan after its last kept one), with the encounters
    /// up to its stamp; returns its kept position.
    fn keep(&mut self, r: usize, i: usize) -> usize {
        let robot = &mut self.robots[r];
        let stamp = robot.stamps[i];
        let p = robot.kept.len();
        robot.kept.push(i);
        let mut here = Vec::new();
        while let Some(&e) = robot.pending.front() {
            if self.encounters[e].stamp_secs > stamp {
                break;
            }
            here.push(e);
            robot.pending.pop_front();
        }
        robot.attached.push(here);
        robot.kept_masks.push(Vec::new());
        robot.by_odometry.push(false);
        p
    }

    fn join_origin(&mut self, r: usize, p: usize) {
        let pose = self.robots[r].kept_pose(p);
        let instance = self.filter.add_instance(|_, _| pose);
        let robot = &mut self.robots[r];
        robot.causal = Some(Cursor { instance, next: p as isize, at: None });
        robot.join = Some(JoinInfo { stamp_secs: robot.kept_stamp(p), via: Via::Origin });
    }

    /// Known mode: a robot enters at its first kept scan, at its team.toml pose moved
    /// into the map frame that the origin's first pose fixes.
    fn join_known(&mut self, r: usize, p: usize) {
        let world_pose = |name: &str| self.spec.initial_poses.get(name).copied().unwrap_or(Pose2::IDENTITY);
        let map_from_world = match self.map_from_world {
            Some(t) => t,
            None => {
                // The origin's first scan may come later than this robot's: its motion
                // pose at its first scan is only known once read, so the map frame is
                // the origin's start as team.toml gives it, i.e. the origin's first
                // motion pose is taken as identity there.
                let origin = self.robots.iter().find(|x| x.name == self.spec.origin);
                let origin_start = origin.and_then(|o| o.motion_poses.first().copied()).unwrap_or(Pose2::IDENTITY);
                let t = origin_start * world_pose(&self.spec.origin).inverse();
                self.map_from_world = Some(t);
                t
            }
        };
        let robot = &self.robots[r];
        // The pose at the first scan, moved on to kept position p (p is 0 here).
        let first = map_from_world * world_pose(&robot.name);
        let pose = first * robot.motion_poses[0].between(&robot.kept_pose(p));
        let instance = self.filter.add_instance(|_, _| pose);
        let robot = &mut self.robots[r];
        robot.causal = Some(Cursor { instance, next: p as isize, at: None });
        let via = if robot.name == self.spec.origin { Via::Origin } else { Via::Known };
        robot.join = Some(JoinInfo { stamp_secs: robot.kept_stamp(p), via });
    }

    /// The other robots' instances that are at about time `stamp`. A causal
    /// instance at its robot's last kept scan stands for the robot until its last
    /// scan read: decimation skipped the scans since, so it has not moved far.
    fn teammates(&self, r: usize, stamp: f64) -> Teammates {
        let tol = self.config.team.teammate_time_s;
        let mut instances = Vec::new();
        for (q, other) in self.robots.iter().enumerate() {
            if q == r {
                continue;
            }
            let latest = other.kept.len().checked_sub(1);
            let read_until = other.stamps.last().copied().unwrap_or(f64::NEG_INFINITY);
            for (c, causal) in [(&other.causal, true), (&other.acausal, false)] {
                let Some((at, instance)) = c.as_ref().and_then(|c| Some((c.at?, c.instance))) else { continue };
                let from = other.kept_stamp(at);
                let until = if causal && Some(at) == latest { read_until.max(from) } else { from };
                if stamp >= from - tol && stamp <= until + tol {
                    instances.push(instance);
                }
            }
        }
        Teammates { instances, radius_m: self.spec.robot_radius_m + self.config.team.teammate_margin_m }
    }

    fn backlog(&self) -> usize {
        self.robots.iter().map(|r| r.backlog()).sum()
    }

    /// The causal instance of robot r takes its next queued scan, if any.
    fn causal_step(&mut self, r: usize) -> bool {
        let robot = &self.robots[r];
        let Some(c) = &robot.causal else { return false };
        let p = c.next;
        if p < 0 || p as usize >= robot.kept.len() {
            return false;
        }
        let p = p as usize;
        let (instance, at) = (c.instance, c.at);
        let motion = match at {
            None => Motion::Stay,
            Some(prev) => Motion::Forward(self.increment(r, instance, prev, p, true)),
        };
        self.update(r, instance, p, motion);
        if let Some(c) = self.robots[r].causal.as_mut() {
            c.next = p as isize + 1;
            c.at = Some(p);
        }
        self.fire(r, InstanceKind::Causal, p);
        true
    }

    /// The acausal instance of robot r takes its next scan back in time, if any.
    fn acausal_step(&mut self, r: usize) -> bool {
        let robot = &self.robots[r];
        let Some(c) = &robot.acausal else { return false };
        if c.next < 0 {
            return false;
        }
        let p = c.next as usize;
        let later = c.at.unwrap_or(p + 1);
        // Ā on the increment that led from scan p to the later scan the instance is at.
        let instance = c.instance;
        let motion = Motion::Reverse(self.increment(r, instance, p, later, false));
        self.update(r, instance, p, motion);
        if let Some(c) = self.robots[r].acausal.as_mut() {
            c.next = p as isize - 1;
            c.at = Some(p);
        }
        self.fire(r, InstanceKind::Acausal, p);
        true
    }

    /// Robot r's motion from kept scan `from` to the next, `to` (`from + 1`), for
    /// its instance `instance` (at `from` when causal, at `to` when acausal): the
    /// motion source's, or its raw odometry's where the particles of more than half
    /// the weight see a teammate in the scan at `to`, the scan whose match made the
    /// front end's motion (`[team] odometry_near_teammates`). The choice is kept for
    /// the loop graph's motion edges.
    fn increment(&mut self, r: usize, instance: usize, from: usize, to: usize, causal: bool) -> Pose2 {
        let robot = &self.robots[r];
        let wanted =
            self.config.team.odometry_near_teammates && self.config.input.motion == MotionSource::Lodometry && robot.has_odometry;
        let by_odometry = wanted && {
            let teammates = self.teammates(r, robot.kept_stamp(to));
            !teammates.instances.is_empty() && {
                let scan = self.kept_scan(r, to);
                let instance_to_scan = if causal { robot.kept_pose(from).between(&robot.kept_pose(to)) } else { Pose2::IDENTITY };
                self.filter.sighting_weight(instance, &teammates, &scan, &instance_to_scan) > 0.5
            }
        };
        let robot = &mut self.robots[r];
        robot.by_odometry[to] = by_odometry;
        robot.kept_increment(from, to)
    }

    fn update(&mut self, r: usize, instance: usize, p: usize, motion: Motion) {
        let t0 = Instant::now();
        let backlog = self.backlog();
        let robot = &self.robots[r];
        let i = robot.kept[p];
        let scan = self.kept_scan(r, p);
        let teammates = self.teammates(r, robot.stamps[i]);
        self.filter.update_among(instance, motion, &scan, i as u32, &teammates);
        if self.overlap_wanted() {
            self.add_map_directions(instance, &scan);
        }
        self.timings.push(UpdateTiming { secs: t0.elapsed().as_secs_f64(), backlog });
        self.update_log.push(LoggedUpdate { robot: r, instance, kept: p, teammates: teammates.instances.into() });
    }

    /// Robot r's kept scan p as the filter takes it (the robots it saw masked out).
    fn kept_scan(&self, r: usize, p: usize) -> PreparedScan {
        let robot = &self.robots[r];
        prepare_taken(&robot.records[robot.kept[p]], &robot.kept_masks[p], &self.config.sensor)
    }

    /// The data has ended: encounters after a robot's last kept scan are attached to
    /// it (and fire at once if its causal instance is already there).
    fn end_of_data(&mut self) {
        for r in 0..self.robots.len() {
            let robot = &mut self.robots[r];
            let Some(last) = robot.kept.len().checked_sub(1) else { continue };
            let rest: Vec<usize> = robot.pending.drain(..).collect();
            let passed = robot.causal.as_ref().is_some_and(|c| c.next as usize > last);
            robot.attached[last].extend(rest.iter().copied());
            if passed {
                for e in rest {
                    self.fire_one(r, InstanceKind::Causal, e);
                }
            }
        }
        self.retry_deferred(true);
    }

    // ---- Results ---------------------------------------------------------------
}
