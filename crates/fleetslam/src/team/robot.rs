//! One robot of the team as the filter sees it: its records, its motion source's
//! poses, Fig. 7's queue of kept scans with a cursor per instance (causal forwards,
//! acausal backwards), and its detections waiting for a scan.

use super::*;

/// Where an instance is in its robot's queue of kept scans.
#[derive(Clone, Debug)]
pub(super) struct Cursor {
    pub(super) instance: usize,
    /// Next kept position to process (causal: upwards; acausal: downwards, -1 when
    /// the queue is empty).
    pub(super) next: isize,
    /// The kept position of the scan the instance is at now, once it has one.
    pub(super) at: Option<usize>,
}

/// One filter update: robot r's instance took its kept scan, with the beams on
/// these other instances dropped.
#[derive(Debug)]
pub(super) struct LoggedUpdate {
    pub(super) robot: usize,
    pub(super) instance: usize,
    pub(super) kept: usize,
    pub(super) teammates: Box<[usize]>,
}

#[derive(Debug)]
pub(super) struct Robot {
    pub(super) name: String,
    pub(super) records: Vec<ScanRecord>,
    /// All of its scans, once known (a complete log at once; pushed data at its end).
    pub(super) total_scans: Option<usize>,
    /// Its detections so far (the next one's index among them).
    pub(super) detection_count: usize,
    pub(super) front_end: Option<Lodometry>,
    pub(super) has_odometry: bool,
    /// Stamp and motion-source pose of every scan read so far.
    pub(super) stamps: Vec<f64>,
    pub(super) motion_poses: Vec<Pose2>,
    /// Scan indices kept by decimation, in time order (the queue).
    pub(super) kept: Vec<usize>,
    /// Encounters (indices) attached to each kept position.
    pub(super) attached: Vec<Vec<usize>>,
    /// Encounters not yet attached (no kept scan at or after them yet).
    pub(super) pending: VecDeque<usize>,
    pub(super) join: Option<JoinInfo>,
    pub(super) causal: Option<Cursor>,
    pub(super) acausal: Option<Cursor>,
    /// This robot's detections of others in the last `[team] detection_mask_s`:
    /// (stamp, the seen robot's centre in this robot's frame).
    pub(super) recent_seen: VecDeque<(f64, Pose2)>,
    /// Front-end results computed ahead of the filter (scan index, motion-source
    /// pose, the detection discs masked out of the scan), oldest first.
    pub(super) ahead: VecDeque<FrontEndAhead>,
    /// Per kept position, the discs (robot frame) its scan is masked with.
    pub(super) kept_masks: Vec<Vec<(f64, f64, f64)>>,
    /// Per kept position, whether the filter moved the robot to it from the kept
    /// scan before by raw odometry (its scan likely showed a teammate) instead of
    /// by the motion source.
    pub(super) by_odometry: Vec<bool>,
    /// Its tries to join by map overlap.
    pub(super) overlap: OverlapState,
}

impl Robot {
    pub(super) fn new(name: String, config: &Config, has_odometry: bool) -> Self {
        let front_end = match config.input.motion {
            MotionSource::Lodometry => Some(Lodometry::new(config.lodometry.clone())),
            MotionSource::Odometry => None,
        };
        Robot {
            name,
            records: Vec::new(),
            total_scans: None,
            detection_count: 0,
            front_end,
            has_odometry,
            stamps: Vec::new(),
            motion_poses: Vec::new(),
            kept: Vec::new(),
            attached: Vec::new(),
            pending: VecDeque::new(),
            join: None,
            causal: None,
            acausal: None,
            recent_seen: VecDeque::new(),
            ahead: VecDeque::new(),
            kept_masks: Vec::new(),
            by_odometry: Vec::new(),
            overlap: OverlapState::default(),
        }
    }

    pub(super) fn kept_stamp(&self, p: usize) -> f64 {
        self.stamps[self.kept[p]]
    }

    pub(super) fn kept_pose(&self, p: usize) -> Pose2 {
        self.motion_poses[self.kept[p]]
    }

    /// The motion from kept position `from` to `to`: raw odometry's where the filter
    /// took it into `to` (`by_odometry`), else the motion source's.
    pub(super) fn kept_increment(&self, from: usize, to: usize) -> Pose2 {
        if self.by_odometry[to] {
            self.records[self.kept[from]].odom.between(&self.records[self.kept[to]].odom)
        } else {
            self.kept_pose(from).between(&self.kept_pose(to))
        }
    }

    /// The kept scans' poses chained by the motions the filter took between them
    /// (`kept_increment`), from the motion source's pose at the first: the motion
    /// source's poses themselves up to the first increment by odometry, and from
    /// each one on, moved by it.
    pub(super) fn kept_motion_poses(&self) -> Vec<Pose2> {
        let mut poses: Vec<Pose2> = Vec::with_capacity(self.kept.len());
        // chained · motion source⁻¹, once an increment came from odometry.
        let mut offset: Option<Pose2> = None;
        for p in 0..self.kept.len() {
            let pose = match poses.last() {
                Some(&last) if self.by_odometry[p] => {
                    let chained = last * self.kept_increment(p - 1, p);
                    offset = Some(chained * self.kept_pose(p).inverse());
                    chained
                }
                _ => offset.map_or(self.kept_pose(p), |o| o * self.kept_pose(p)),
            };
            poses.push(pose);
        }
        poses
    }

    /// The motion source's pose at time `t`, interpolated between the scans read so
    /// far (held at the ends).
    pub(super) fn motion_at(&self, t: f64) -> Pose2 {
        let n = self.stamps.len();
        let k = self.stamps.partition_point(|&s| s <= t);
        if k == 0 {
            return self.motion_poses[0];
        }
        if k >= n {
            return self.motion_poses[n - 1];
        }
        let (t0, t1) = (self.stamps[k - 1], self.stamps[k]);
        let a = if t1 > t0 { (t - t0) / (t1 - t0) } else { 0.0 };
        let d = self.motion_poses[k - 1].between(&self.motion_poses[k]);
        self.motion_poses[k - 1] * Pose2::new(a * d.x, a * d.y, a * d.theta)
    }

    /// Kept scans not yet processed by either instance.
    pub(super) fn backlog(&self) -> usize {
        let causal = self.causal.as_ref().map(|c| self.kept.len() as isize - c.next).unwrap_or(0);
        let acausal = self.acausal.as_ref().map(|c| c.next + 1).unwrap_or(0);
        (causal.max(0) + acausal.max(0)) as usize
    }
}
