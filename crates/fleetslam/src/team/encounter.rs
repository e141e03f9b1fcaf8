//! Encounters (the paper's section III-C to III-E): a robot's detection of another,
//! what became of it (joined, ignored, weighed, unused), and the joins: the observed
//! robot's causal and acausal instances placed at the observer's pose in each particle
//! composed with the measurement (eq. 6), spread by the detector's noise.

use super::*;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InstanceKind {
    Causal,
    Acausal,
}

impl InstanceKind {
    pub fn name(self) -> &'static str {
        match self {
            InstanceKind::Causal => "causal",
            InstanceKind::Acausal => "acausal",
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// This encounter joined the observed robot.
    Joined,
    /// The observed robot was already in the map (recorded, not used).
    Ignored,
    /// The observed robot was already in the map and the encounter weighed the
    /// particles (`[team] encounter_updates`).
    Weighed,
    /// The observer's data at that time never entered the map, or the encounter
    /// could not be used (see its note).
    Unused,
}

impl Outcome {
    pub fn name(self) -> &'static str {
        match self {
            Outcome::Joined => "joined",
            Outcome::Ignored => "ignored",
            Outcome::Weighed => "weighed",
            Outcome::Unused => "unused",
        }
    }
}

/// One ROBOTSEEN line and what became of it.
#[derive(Clone, Debug)]
pub struct Encounter {
    pub stamp_secs: f64,
    pub observer: usize,
    /// Index of the observed robot, None when the name is not a robot of the team.
    pub observed: Option<usize>,
    pub observed_name: String,
    /// The observed robot's centre in the observer's robot frame.
    pub pose: Pose2,
    /// The line in the observer's log.
    pub line: usize,
    /// Keys the join noise's random stream: (observer, index among its detections),
    /// so it is the same whether the data comes whole or pushed piece by piece.
    pub(super) key: u64,
    /// Which instance of the observer reached it.
    pub instance: Option<InstanceKind>,
    pub outcome: Outcome,
    pub note: Option<String>,
}

/// How a robot came into the map.
#[derive(Clone, Debug)]
pub enum Via {
    Origin,
    Known,
    Encounter {
        observer: usize,
        instance: InstanceKind,
        encounter: usize,
    },
    /// Its scans fit the map (`overlap.rs`).
    Overlap(OverlapJoin),
}

#[derive(Clone, Debug)]
pub struct JoinInfo {
    pub stamp_secs: f64,
    pub via: Via,
}

impl TeamMapper {
    /// The encounters attached to kept position p of robot r, reached by its `kind`
    /// instance.
    pub(super) fn fire(&mut self, r: usize, kind: InstanceKind, p: usize) {
        let attached = std::mem::take(&mut self.robots[r].attached[p]);
        for &e in &attached {
            self.fire_one(r, kind, e);
        }
        self.robots[r].attached[p] = attached;
    }

    pub(super) fn fire_one(&mut self, r: usize, kind: InstanceKind, e: usize) {
        let enc = &mut self.encounters[e];
        if enc.instance.is_some() {
            return; // fired already
        }
        enc.instance = Some(kind);
        let Some(q) = enc.observed else { return };
        if self.robots[q].join.is_some() {
            enc.outcome = Outcome::Ignored;
            if self.config.team.encounter_updates && self.weigh_encounter(r, kind, e, q) {
                self.encounters[e].outcome = Outcome::Weighed;
            }
            return;
        }
        if self.config.team.mode == TeamMode::Known {
            enc.outcome = Outcome::Ignored;
            enc.note = Some(format!("known mode: {} enters at its first scan", self.robots[q].name));
            return;
        }
        if !self.try_join(r, kind, e, false) {
            self.deferred.push((r, kind, e));
        }
    }

    /// A later encounter between robots in the map as a measurement: each particle
    /// is weighed by how well its poses of the two robots agree with it. Needs an
    /// instance of the observed robot at about the encounter's time; returns whether
    /// it weighed.
    pub(super) fn weigh_encounter(&mut self, r: usize, kind: InstanceKind, e: usize, q: usize) -> bool {
        let (sxy, sth) = (self.spec.detector_sigma_xy_m, self.spec.detector_sigma_theta_rad);
        if !(sxy > 0.0 && sth > 0.0) {
            return false;
        }
        let (t, measured) = (self.encounters[e].stamp_secs, self.encounters[e].pose);
        let observer = &self.robots[r];
        let cursor = match kind {
            InstanceKind::Causal => observer.causal.as_ref(),
            InstanceKind::Acausal => observer.acausal.as_ref(),
        };
        let Some((obs_instance, Some(obs_at))) = cursor.map(|c| (c.instance, c.at)) else { return false };
        let observed = &self.robots[q];
        // The motion source bridges from the instance's scan to the encounter; a robot
        // standing still has one scan per stationary_update_s.
        let tolerance = self.config.team.teammate_time_s + self.config.team.stationary_update_s;
        let Some((seen_instance, seen_at)) = [&observed.causal, &observed.acausal]
            .into_iter()
            .flatten()
            .filter_map(|c| c.at.map(|at| (c.instance, at)))
            .filter(|&(_, at)| (observed.kept_stamp(at) - t).abs() <= tolerance)
            .min_by(|a, b| (observed.kept_stamp(a.1) - t).abs().total_cmp(&(observed.kept_stamp(b.1) - t).abs()))
        else {
            return false;
        };
        let observer_to_t = observer.kept_pose(obs_at).between(&observer.motion_at(t));
        let seen_to_t = observed.kept_pose(seen_at).between(&observed.motion_at(t));
        let scale = self.config.sensor.likelihood_scale;
        self.filter.weigh(|p| {
            let at_observer = p.instances[obs_instance].pose * observer_to_t;
            let at_seen = p.instances[seen_instance].pose * seen_to_t;
            let predicted = at_observer.between(&at_seen);
            let (dx, dy) = (predicted.x - measured.x, predicted.y - measured.y);
            let dth = crate::geometry::normalize_angle(predicted.theta - measured.theta);
            -0.5 * scale * ((dx * dx + dy * dy) / (sxy * sxy) + dth * dth / (sth * sth))
        });
        true
    }

    /// Retries the joins that waited for the observed robot's scans around their
    /// encounter (the observed robot's data at that time had not arrived yet).
    pub(super) fn retry_deferred(&mut self, final_try: bool) {
        let waiting = std::mem::take(&mut self.deferred);
        for (r, kind, e) in waiting {
            let q = self.encounters[e].observed;
            if q.is_some_and(|q| self.robots[q].join.is_some()) {
                self.encounters[e].outcome = Outcome::Ignored;
            } else if !self.try_join(r, kind, e, final_try) {
                self.deferred.push((r, kind, e));
            }
        }
    }

    /// Joins the robot that encounter e observed, from the observer's `kind`
    /// instance; false when the observed robot's scans around the encounter have not
    /// all arrived yet (and `final_try` is not set).
    pub(super) fn try_join(&mut self, r: usize, kind: InstanceKind, e: usize, final_try: bool) -> bool {
        let enc = &self.encounters[e];
        let Some(q) = enc.observed else { return true };
        let (t, measured, key) = (enc.stamp_secs, enc.pose, enc.key);
        let tolerance = self.config.team.join_time_s;
        let observed = &self.robots[q];
        let later_scan_read = observed.kept.last().is_some_and(|&i| observed.stamps[i] >= t)
            || observed.stamps.last().is_some_and(|&s| s > t + tolerance)
            || observed.total_scans == Some(observed.stamps.len());
        if !later_scan_read && !final_try {
            return false;
        }
        // The observed robot must have data around the encounter. It enters at its
        // scan nearest the encounter: queued now if decimation skipped it and nothing
        // after it is queued yet (a robot standing still keeps one scan per
        // `stationary_update_s`), else at the nearest queued scan, the motion source
        // bridging the time between.
        let n = observed.stamps.partition_point(|&s| s < t);
        let nearest_read = [n.checked_sub(1), (n < observed.stamps.len()).then_some(n)]
            .into_iter()
            .flatten()
            .min_by(|&a, &b| (observed.stamps[a] - t).abs().total_cmp(&(observed.stamps[b] - t).abs()))
            .filter(|&i| (observed.stamps[i] - t).abs() <= tolerance);
        let Some(i) = nearest_read else {
            let note = format!("{} has no scan within {tolerance} s of this encounter ([team] join_time_s)", observed.name);
            self.warnings.push(format!("{}: encounter at {t:.3} s: {note}", self.robots[r].name));
            self.encounters[e].note = Some(note);
            return true;
        };
        let k = if observed.kept.last().is_some_and(|&last| i > last) {
            self.keep(q, i)
        } else {
            let observed = &self.robots[q];
            let k = observed.kept.partition_point(|&j| observed.stamps[j] < t);
            [k.checked_sub(1), (k < observed.kept.len()).then_some(k)]
                .into_iter()
                .flatten()
                .min_by(|&a, &b| (observed.kept_stamp(a) - t).abs().total_cmp(&(observed.kept_stamp(b) - t).abs()))
                .unwrap_or(0)
        };
        let observed = &self.robots[q];
        // Observer at the encounter time, then the observed robot at its scan k, each
        // moved along its own motion source from the scan its instance is at.
        let observer = &self.robots[r];
        let cursor = match kind {
            InstanceKind::Causal => observer.causal.as_ref(),
            InstanceKind::Acausal => observer.acausal.as_ref(),
        };
        let Some((observer_instance, Some(at))) = cursor.map(|c| (c.instance, c.at)) else { return true };
        let observer_to_t = observer.kept_pose(at).between(&observer.motion_at(t));
        let t_to_observed_scan = observed.motion_at(t).between(&observed.kept_pose(k));
        let (sxy, sth) = (self.spec.detector_sigma_xy_m, self.spec.detector_sigma_theta_rad);
        let seed = self.filter.seed();
        let poses: Vec<Pose2> = self
            .filter
            .particles
            .iter()
            .enumerate()
            .map(|(i, part)| {
                let mut rng = stream(seed, JOIN_KEY ^ mix64(key), i as u64);
                let mut n = || -> f64 { rng.sample(StandardNormal) };
                let noisy = Pose2::new(measured.x + sxy * n(), measured.y + sxy * n(), measured.theta + sth * n());
                part.instances[observer_instance].pose * observer_to_t * noisy * t_to_observed_scan
            })
            .collect();
        let join = JoinInfo { stamp_secs: t, via: Via::Encounter { observer: r, instance: kind, encounter: e } };
        let causal = self.start_instances(q, k, &poses, join);
        self.encounters[e].outcome = Outcome::Joined;
        // Where the robot's scans fit the map then, reported if it is elsewhere.
        self.check_join_by_overlap(q, k, causal);
        true
    }

    /// Robot q joins at its kept position k, at `poses` (one per particle): its
    /// causal instance (returned), and in virtual mode its acausal one.
    pub(super) fn start_instances(&mut self, q: usize, k: usize, poses: &[Pose2], join: JoinInfo) -> usize {
        let causal = self.filter.add_instance(|i, _| poses[i]);
        let acausal = (self.config.team.mode == TeamMode::Virtual).then(|| self.filter.add_instance(|i, _| poses[i]));
        let robot = &mut self.robots[q];
        robot.causal = Some(Cursor { instance: causal, next: k as isize, at: None });
        // The acausal instance starts at scan k too; its first step goes to k - 1.
        robot.acausal = acausal.map(|instance| Cursor { instance, next: k as isize - 1, at: Some(k) });
        robot.join = Some(join);
        causal
    }
}
