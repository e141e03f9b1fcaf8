//! Loop closing after the run (beyond the paper): a pose graph over the best
//! particle's path.
//!
//! The filter closes a loop only where one of its particles drifted as the robot
//! did; with tens of particles and a loop of a hundred metres it often has none
//! within the sensor model's reach, and the path comes back a metre or so beside
//! itself (ACES's outer loop, in every seed). Here the path's nodes, one per
//! `keyframe_spacing_m` of travel, are tied to each other by the front end's motion
//! between them (lodometry's, matched scan to local map, is closer to the truth
//! than the path's, which carries the motion noise the particles were drawn with;
//! with raw odometry, by the path's own motion), and each node that comes back
//! near an earlier one (`max_distance_m`, after `min_separation_s` and
//! `min_travel_m`) is matched, by the front end's
//! correlative search and point-to-line refinement, against the map the path drew
//! around the earlier node. Every good match (`min_quality`) is an edge whose
//! information is the match's own (small along a corridor); Gauss-Newton with a
//! Cauchy kernel on the loop edges then moves the nodes, and every pose of the path
//! moves with the nodes on either side of it. A second pass (`passes`) matches again
//! on the path so moved, which closes loops that came back too far off for the first.
//!
//! The same graph holds a whole team (`close_team_loops`): one chain of nodes per
//! robot (its acausal part, driven back in time, and its causal part, in scan
//! order: the two meet at the scan where it joined), loop edges within a robot and
//! across robots (a node is also matched against the nearest node of any other
//! robot, whatever their times), and an edge for every encounter between two robots
//! in the map, weighed by the detector's noise. Loop and encounter edges carry the
//! Cauchy kernel, so a wrong match or a bad detection cannot bend the map. One robot
//! is the team of one chain and no encounters: `close_loops`.

use crate::config::LoopsConfig;
use crate::frontend::field::SurfaceField;
use crate::frontend::lodometry::every_nth;
use crate::frontend::matcher::{branch_and_bound_search, correlative_search, match_scan, normal_equations, SearchWindow};
use crate::frontend::LodometryConfig;
use crate::geometry::{normalize_angle, Pose2};
use rayon::prelude::*;
use std::time::Instant;

/// One pose of the path, with what its scan saw.
#[derive(Clone, Copy, Debug)]
pub struct PathScan<'a> {
    pub world_from_robot: Pose2,
    /// The front end's pose of the scan, where the motion edges follow it
    /// (`MotionSource::steers_motion_edges`); None: they follow the path.
    pub odom_from_robot: Option<Pose2>,
    pub stamp_secs: f64,
    /// End points in the robot frame (the front end's selection, `select_points`).
    pub points_in_robot: &'a [(f64, f64)],
}

#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LoopStats {
    pub keyframes: usize,
    /// Nodes matched against an earlier node's map (of its own robot or another).
    pub matches_tried: usize,
    /// Edges from each chain's own motion.
    pub motion_edges: usize,
    /// Edges from the path's own shape (`shape_edge_m`).
    pub shape_edges: usize,
    /// Loop edges within a robot.
    pub loop_edges: usize,
    /// Loop edges between two robots.
    pub cross_robot_edges: usize,
    /// Encounter edges (`Relation`s).
    pub encounter_edges: usize,
    /// Nodes the wide search matched, and the loop edges it added (counted in
    /// `loop_edges` and `cross_robot_edges` too).
    pub wide_matches_tried: usize,
    pub wide_edges: usize,
    /// Encounter edges the kernel left with less than a tenth of their weight: the
    /// map disagrees with them by more than 9 standard deviations.
    pub rejected_encounters: usize,
    pub secs: f64,
}

/// A measured pose between two scans of the graph, beside the loops it finds: an
/// encounter. `b` is the pose of scan (chain_b, index_b) in the frame of scan
/// (chain_a, index_a), with independent noise of these standard deviations.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Relation {
    pub a: (usize, usize),
    pub b: (usize, usize),
    pub z: Pose2,
    pub sigma_xy_m: f64,
    pub sigma_theta_rad: f64,
}

pub(crate) type Mat3 = [[f64; 3]; 3];
const ZERO3: Mat3 = [[0.0; 3]; 3];

/// `z` is node b's pose in node a's frame; `info` weighs the residual
/// (R_aᵀ(t_b − t_a) − z_t, θ_b − θ_a − z_θ).
#[derive(Clone, Copy, Debug)]
struct Edge {
    a: usize,
    b: usize,
    z: Pose2,
    info: Mat3,
    robust: bool,
}

/// Squared Cauchy scale of a loop edge's weighted residual.
const CAUCHY_SCALE2: f64 = 9.0;
/// Points of the later scan farther than this from it are left out of its match
/// (the earlier node's map is drawn this far around the later node, plus the window).
const MATCH_RANGE_M: f64 = 8.0;
/// Points that drive the correlative search (the refinement takes them all).
const SEARCH_POINTS: usize = 150;
/// Every this many scans of the span around the earlier node draw its map.
const SUBMAP_STEP: usize = 4;
/// Conjugate-gradient iterations per Gauss-Newton step: an inexact step, which the
/// next one corrects (at most 100 cost 0.05 s on Intel's 1217 nodes; 500, 0.23 s, for
/// the same relation errors).
const CG_ITERATIONS: usize = 100;
/// A failed match is tried again once one of its nodes has moved this much.
const RETRY_AFTER_M: f64 = 0.25;
/// The coarse search's cells; the fine search then covers one coarse cell.
const COARSE_RESOLUTION_M: f64 = 0.15;
/// The coarse search's heading step; the fine search then covers one step.
const COARSE_ANGLE_STEP_RAD: f64 = 0.02;

/// The path's poses after loop closing, one per entry of `path`. With `parallel`
/// the matches run side by side (rayon), with the same results.
pub fn close_loops(
    path: &[PathScan],
    lodometry: &LodometryConfig,
    config: &LoopsConfig,
    parallel: bool,
) -> (Vec<Pose2>, LoopStats) {
    let (mut poses, stats) = close_team_loops(&[path], &[], lodometry, config, parallel);
    (poses.pop().unwrap_or_default(), stats)
}

/// A team's paths after loop closing: `chains[c]` is robot c's path in scan order,
/// and the result has a pose for each of its entries. `relations` are the
/// encounters between scans of the chains.
pub fn close_team_loops(
    chains: &[&[PathScan]],
    relations: &[Relation],
    lodometry: &LodometryConfig,
    config: &LoopsConfig,
    parallel: bool,
) -> (Vec<Vec<Pose2>>, LoopStats) {
    let started = Instant::now();
    // The chains end to end: global index i is entry i - starts[c] of chain c.
    let mut starts = Vec::with_capacity(chains.len() + 1);
    let mut path: Vec<PathScan> = Vec::new();
    let mut chain_of = Vec::new();
    for (c, chain) in chains.iter().enumerate() {
        starts.push(path.len());
        path.extend_from_slice(chain);
        chain_of.extend(std::iter::repeat_n(c, chain.len()));
    }
    starts.push(path.len());
    let split = |poses: Vec<Pose2>| -> Vec<Vec<Pose2>> { starts.windows(2).map(|w| poses[w[0]..w[1]].to_vec()).collect() };
    let path = &path[..];
    let n = path.len();
    let poses: Vec<Pose2> = path.iter().map(|p| p.world_from_robot).collect();
    let global = |(c, i): (usize, usize)| (c < chains.len() && i < chains[c].len()).then(|| starts[c] + i);
    let relations: Vec<(usize, usize, &Relation)> =
        relations.iter().filter_map(|r| Some((global(r.a)?, global(r.b)?, r))).filter(|(a, b, _)| a != b).collect();
    if n < 3 {
        return (split(poses), LoopStats::default());
    }
    // Travel along each chain (none between the end of one and the start of the next).
    let mut travel = vec![0.0f64; n];
    for i in 1..n {
        let step = if chain_of[i] == chain_of[i - 1] { poses[i - 1].between(&poses[i]).translation_norm() } else { 0.0 };
        travel[i] = travel[i - 1] + step;
    }
    // Nodes: each chain's first and last scan, and one per keyframe_spacing_m (or
    // 0.5 rad) between.
    let mut keys = Vec::new();
    for w in starts.windows(2).filter(|w| w[1] > w[0]) {
        let (first, end) = (w[0], w[1]);
        keys.push(first);
        for i in first + 1..end {
            let d = poses[*keys.last().unwrap_or(&first)].between(&poses[i]);
            if d.translation_norm() >= config.keyframe_spacing_m || d.theta.abs() >= 0.5 || i == end - 1 {
                keys.push(i);
            }
        }
    }
    // The node nearest scan i along its chain (a chain's first and last scans are
    // nodes, so it is one of the two around i).
    let node_of = |i: usize| -> usize {
        let k = keys.partition_point(|&key| key <= i) - 1;
        if keys[k] == i || k + 1 == keys.len() || chain_of[keys[k + 1]] != chain_of[i] || i - keys[k] <= keys[k + 1] - i {
            k
        } else {
            k + 1
        }
    };

    let mut sequence = Vec::with_capacity(keys.len());
    for k in 1..keys.len() {
        if chain_of[keys[k - 1]] != chain_of[keys[k]] {
            continue;
        }
        let (a, b) = (&path[keys[k - 1]], &path[keys[k]]);
        let z = match (a.odom_from_robot, b.odom_from_robot) {
            (Some(a), Some(b)) => a.between(&b),
            _ => poses[keys[k - 1]].between(&poses[keys[k]]),
        };
        let d = z.translation_norm();
        let sigma_t = 0.01 + config.sequence_sigma_m * d;
        let sigma_r = 0.002 + config.sequence_sigma_rad * d + 0.01 * z.theta.abs();
        sequence.push(Edge { a: k - 1, b: k, z, info: isotropic_info(sigma_t, sigma_r), robust: false });
    }
    let motion_edges = sequence.len();
    // Shape edges: where the motion edges follow the front end, the path's own pose
    // across every `shape_edge_m` of travel too. The front end is the better of the
    // two over a step, the path over tens of metres (its particles' map holds it
    // where the front end's heading drifts: 0.18 rad over 500 m of fr-clinic).
    if config.shape_edge_m > 0.0 {
        let mut anchor = 0;
        for k in 1..keys.len() {
            let (a, b) = (keys[anchor], keys[k]);
            if chain_of[a] != chain_of[b] || path[a].odom_from_robot.is_none() || path[b].odom_from_robot.is_none() {
                anchor = k;
                continue;
            }
            let d = travel[b] - travel[a];
            if d < config.shape_edge_m {
                continue;
            }
            let info = isotropic_info(config.shape_sigma_m * d, config.shape_sigma_rad * d);
            if info.iter().flatten().all(|v| v.is_finite()) {
                sequence.push(Edge { a: anchor, b: k, z: poses[a].between(&poses[b]), info, robust: false });
            }
            anchor = k;
        }
    }
    // An encounter ties the nodes nearest its two scans, bridged to them along the
    // paths (a few tenths of a metre at most).
    let encounters: Vec<Edge> = relations
        .iter()
        .filter_map(|&(a, b, r)| {
            let info = isotropic_info(r.sigma_xy_m, r.sigma_theta_rad);
            let finite = info.iter().flatten().all(|v| v.is_finite());
            let (ka, kb) = (node_of(a), node_of(b));
            let z = poses[keys[ka]].between(&poses[a]) * r.z * poses[b].between(&poses[keys[kb]]);
            (finite && ka != kb).then_some(Edge { a: ka, b: kb, z, info, robust: true })
        })
        .collect();

    // Each pass looks for loops on the path as the last one left it (the first, on
    // the filter's), so nodes it brought close enough get matched too. A node with
    // a loop edge is done; one whose match failed is tried again only with another
    // earlier node, or once either node has moved. Every pass solves the whole graph
    // again from where the last left it.
    let old: Vec<Pose2> = keys.iter().map(|&i| poses[i]).collect();
    let mut current = poses.clone();
    let mut loops: Vec<Edge> = Vec::new();
    let mut stats = LoopStats { keyframes: keys.len(), ..LoopStats::default() };
    // Per node, [within its robot, across robots]: whether it has a loop edge, and
    // the last match that failed.
    let mut linked = vec![[false; 2]; keys.len()];
    let mut failed: Vec<[Option<(usize, Pose2, Pose2)>; 2]> = vec![[None; 2]; keys.len()];
    let moved = |then: &Pose2, now: &Pose2| (then.x - now.x).hypot(then.y - now.y) > RETRY_AFTER_M;
    let cross = |ka: usize, kb: usize| usize::from(chain_of[keys[ka]] != chain_of[keys[kb]]);
    let mut solved = false;
    // Solves the graph from where `current` has it, and moves the path with it.
    let solve = |current: &[Pose2], loops: &[Edge]| -> Vec<Pose2> {
        let mut nodes: Vec<Pose2> = keys.iter().map(|&i| current[i]).collect();
        let edges: Vec<Edge> = sequence.iter().chain(loops).chain(&encounters).copied().collect();
        let held = held_nodes(keys.len(), &edges);
        for _ in 0..config.iterations {
            let Some(step) = gauss_newton_step(&nodes, &edges, &held) else { break };
            let mut largest = 0.0f64;
            for (node, dx) in nodes.iter_mut().zip(&step) {
                *node = Pose2::new(node.x + dx[0], node.y + dx[1], node.theta + dx[2]);
                largest = largest.max(dx[0].abs()).max(dx[1].abs()).max(dx[2].abs());
            }
            if largest < 1e-4 {
                break;
            }
        }
        move_with_nodes(&poses, &travel, &keys, &old, &nodes)
    };
    // Local passes until they find nothing more, then the wide search on from
    // `cursor` for one verified group of matches; if the graph takes it, local
    // passes again around the path so moved.
    let mut passes_left = config.passes;
    let mut cursor = 0;
    loop {
        if passes_left == 0 {
            if !config.wide_search || cursor >= keys.len() {
                break;
            }
            let graph: Vec<Edge> = sequence.iter().chain(&loops).chain(&encounters).copied().collect();
            let wide = WideSearch { path, chain_of: &chain_of, poses: &current, travel: &travel, keys: &keys, lodometry, config };
            let (group, next, tried) = wide.next_group(&graph, cursor, parallel);
            stats.wide_matches_tried += tried;
            cursor = next;
            let Some(group) = group else { break };
            // The group pulls the graph first without the kernel (which would give
            // edges metres off no weight), then keeps its place with it.
            let before = loops.len();
            loops.extend(group.iter().map(|e| Edge { robust: false, ..*e }));
            let pulled = solve(&current, &loops);
            for e in &mut loops[before..] {
                e.robust = true;
            }
            let moved_path = solve(&pulled, &loops);
            let nodes: Vec<Pose2> = keys.iter().map(|&i| moved_path[i]).collect();
            // The graph must agree with the group: a wrong place fights the loops
            // and the motion, and is dropped.
            if loops[before..].iter().any(|e| cauchy_weight(&nodes, e) < 0.1) {
                loops.truncate(before);
                continue;
            }
            for e in &loops[before..] {
                linked[e.b][cross(e.a, e.b)] = true;
            }
            stats.wide_edges += group.len();
            current = moved_path;
            solved = true;
            passes_left = config.passes;
            continue;
        }
        passes_left -= 1;
        let candidates: Vec<(usize, usize)> = candidates(path, &chain_of, &current, &travel, &keys, config)
            .into_iter()
            .filter(|&(ka, kb)| {
                let x = cross(ka, kb);
                !linked[kb][x]
                    && failed[kb][x]
                        .is_none_or(|(a, pa, pb)| a != ka || moved(&pa, &current[keys[ka]]) || moved(&pb, &current[keys[kb]]))
            })
            .collect();
        // (The encounters alone are worth one solve.)
        if candidates.is_empty() && (solved || encounters.is_empty()) {
            passes_left = 0;
            continue;
        }
        let try_match = |&(ka, kb): &(usize, usize)| {
            let span = chain_span(&starts, chain_of[keys[ka]]);
            match_node(path, &current, &travel, span, keys[ka], keys[kb], lodometry, config).map(|(z, info)| Edge {
                a: ka,
                b: kb,
                z,
                info,
                robust: true,
            })
        };
        let matched: Vec<Option<Edge>> =
            if parallel { candidates.par_iter().map(try_match).collect() } else { candidates.iter().map(try_match).collect() };
        stats.matches_tried += candidates.len();
        let before = loops.len();
        for (&(ka, kb), edge) in candidates.iter().zip(matched) {
            let x = cross(ka, kb);
            match edge {
                Some(edge) => {
                    linked[kb][x] = true;
                    loops.push(edge);
                }
                None => failed[kb][x] = Some((ka, current[keys[ka]], current[keys[kb]])),
            }
        }
        if loops.len() == before && (solved || encounters.is_empty()) {
            passes_left = 0;
            continue;
        }
        solved = true;
        current = solve(&current, &loops);
    }
    stats.motion_edges = motion_edges;
    stats.shape_edges = sequence.len() - motion_edges;
    stats.cross_robot_edges = loops.iter().filter(|e| cross(e.a, e.b) == 1).count();
    stats.loop_edges = loops.len() - stats.cross_robot_edges;
    stats.encounter_edges = encounters.len();
    let nodes: Vec<Pose2> = keys.iter().map(|&i| current[i]).collect();
    stats.rejected_encounters = encounters.iter().filter(|e| cauchy_weight(&nodes, e) < 0.1).count();
    stats.secs = started.elapsed().as_secs_f64();
    (split(current), stats)
}

/// The information of independent noise of `sigma_xy_m` on each axis and
/// `sigma_theta_rad` in heading.
fn isotropic_info(sigma_xy_m: f64, sigma_theta_rad: f64) -> Mat3 {
    let mut info = ZERO3;
    info[0][0] = 1.0 / (sigma_xy_m * sigma_xy_m);
    info[1][1] = info[0][0];
    info[2][2] = 1.0 / (sigma_theta_rad * sigma_theta_rad);
    info
}

/// Global indices [first, end) of chain c.
fn chain_span(starts: &[usize], c: usize) -> (usize, usize) {
    (starts[c], starts[c + 1])
}

/// The nodes held fixed: node 0, and the first node of every part of the graph the
/// edges do not tie to it (a robot that nothing joins to the rest keeps its frame).
fn held_nodes(k: usize, edges: &[Edge]) -> Vec<usize> {
    let mut parent: Vec<usize> = (0..k).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    for e in edges {
        let (a, b) = (root(&mut parent, e.a), root(&mut parent, e.b));
        if a != b {
            parent[a.max(b)] = a.min(b);
        }
    }
    (0..k).filter(|&i| root(&mut parent, i) == i).collect()
}

/// The residual of edge e at `nodes` and its Jacobians in the two nodes.
fn residual(nodes: &[Pose2], e: &Edge) -> ([f64; 3], Mat3, Mat3) {
    let (pa, pb) = (&nodes[e.a], &nodes[e.b]);
    let (s, c) = pa.theta.sin_cos();
    let (dx, dy) = (pb.x - pa.x, pb.y - pa.y);
    let r = [c * dx + s * dy - e.z.x, -s * dx + c * dy - e.z.y, normalize_angle(pb.theta - pa.theta - e.z.theta)];
    let ja = [[-c, -s, -s * dx + c * dy], [s, -c, -c * dx - s * dy], [0.0, 0.0, -1.0]];
    let jb = [[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]];
    (r, ja, jb)
}

/// The Cauchy kernel's weight of a robust edge at `nodes` (1 for the others).
fn cauchy_weight(nodes: &[Pose2], e: &Edge) -> f64 {
    if !e.robust {
        return 1.0;
    }
    let (r, ..) = residual(nodes, e);
    let chi2 = dot(&r, &mat_vec(&e.info, &r));
    1.0 / (1.0 + chi2 / CAUCHY_SCALE2)
}

/// For every other node, its nearest earlier node of the same robot that is far
/// enough back, in time and travel, and its nearest node of any other robot, each
/// within reach where `poses` has them (every node costs more time and closes the
/// loops no better); looked up in square buckets as wide as the reach. Pairs of
/// indices into `keys`.
fn candidates(
    path: &[PathScan],
    chain_of: &[usize],
    poses: &[Pose2],
    travel: &[f64],
    keys: &[usize],
    config: &LoopsConfig,
) -> Vec<(usize, usize)> {
    let cell = config.max_distance_m.max(config.cross_robot_distance_m).max(0.5);
    let bucket = |p: &Pose2| ((p.x / cell).floor() as i64, (p.y / cell).floor() as i64);
    let mut buckets: std::collections::HashMap<(i64, i64), Vec<usize>> = std::collections::HashMap::new();
    for (ka, &a) in keys.iter().enumerate() {
        buckets.entry(bucket(&poses[a])).or_default().push(ka);
    }
    (0..keys.len())
        .step_by(2)
        .flat_map(|kb| {
            let (b, pb) = (keys[kb], poses[keys[kb]]);
            let (cx, cy) = bucket(&pb);
            // [within the robot, across robots]
            let mut best: [Option<(f64, usize)>; 2] = [None, None];
            for (dx, dy) in (-1..=1).flat_map(|dx| (-1..=1).map(move |dy| (dx, dy))) {
                for &ka in buckets.get(&(cx + dx, cy + dy)).map_or(&[][..], |v| v.as_slice()) {
                    let a = keys[ka];
                    let x = usize::from(chain_of[a] != chain_of[b]);
                    if x == 0
                        && (ka >= kb
                            || path[b].stamp_secs - path[a].stamp_secs < config.min_separation_s
                            || travel[b] - travel[a] < config.min_travel_m)
                    {
                        continue;
                    }
                    let d = (poses[a].x - pb.x).hypot(poses[a].y - pb.y);
                    let reach = if x == 0 { config.max_distance_m } else { config.cross_robot_distance_m };
                    if d <= reach && best[x].is_none_or(|(bd, bka)| (d, ka) < (bd, bka)) {
                        best[x] = Some((d, ka));
                    }
                }
            }
            best.into_iter().flatten().map(move |(_, ka)| (ka, kb))
        })
        .collect()
}

/// Every pose of the path moved with the correction (new · old⁻¹) of the nodes on
/// either side of it, blended by travel.
fn move_with_nodes(poses: &[Pose2], travel: &[f64], keys: &[usize], old: &[Pose2], nodes: &[Pose2]) -> Vec<Pose2> {
    let corrections: Vec<Pose2> = nodes.iter().zip(old).map(|(new, old)| *new * old.inverse()).collect();
    let mut out = Vec::with_capacity(poses.len());
    let mut k = 0;
    for i in 0..poses.len() {
        while k + 1 < keys.len() && keys[k + 1] <= i {
            k += 1;
        }
        let correction = if k + 1 < keys.len() {
            let (i0, i1) = (keys[k], keys[k + 1]);
            let span = travel[i1] - travel[i0];
            let f = if span > 1e-9 { (travel[i] - travel[i0]) / span } else { (i - i0) as f64 / (i1 - i0) as f64 };
            blend(&corrections[k], &corrections[k + 1], f)
        } else {
            corrections[k]
        };
        out.push(correction * poses[i]);
    }
    out
}

/// (1 − f)·a + f·b, component by component (the angle along the shorter way).
fn blend(a: &Pose2, b: &Pose2, f: f64) -> Pose2 {
    Pose2::new(a.x + f * (b.x - a.x), a.y + f * (b.y - a.y), a.theta + f * normalize_angle(b.theta - a.theta))
}

/// Matches node b's scan against the map its chain (global indices `span`) drew
/// around node a: node b's pose in node a's frame and its information, if the
/// match is good.
#[allow(clippy::too_many_arguments)]
fn match_node(
    path: &[PathScan],
    poses: &[Pose2],
    travel: &[f64],
    span: (usize, usize),
    a: usize,
    b: usize,
    lodometry: &LodometryConfig,
    config: &LoopsConfig,
) -> Option<(Pose2, Mat3)> {
    let predicted = poses[b];
    let points = match_points(&path[b], lodometry)?;
    let search_points = every_nth(&points, SEARCH_POINTS);
    let chain = &travel[span.0..span.1];
    let from = span.0 + chain.partition_point(|&t| t < travel[a] - config.submap_span_m);
    let to = span.0 + chain.partition_point(|&t| t <= travel[a] + config.submap_span_m);
    let reach = MATCH_RANGE_M + config.window_m + 1.0;
    // Every SUBMAP_STEP-th scan of the span: neighbours overlap almost entirely.
    let scans = world_scans(path, poses, (from..to).step_by(SUBMAP_STEP), &predicted, reach);
    let search = match_search(lodometry, config);
    let window = SearchWindow { linear_m: config.window_m, angular_rad: config.window_rad };
    let coarse = coarse_field(&scans, &predicted, window.linear_m, lodometry);
    let coarse_search = LodometryConfig { search_angle_step_rad: COARSE_ANGLE_STEP_RAD, ..search.clone() };
    let (found, _, at_edge) = correlative_search(&coarse, &search_points, &predicted, window, &coarse_search);
    if at_edge {
        return None;
    }
    let (matched, hessian) = fine_match(&scans, &points, &search_points, &found, &search, lodometry, config)?;
    Some((poses[a].between(&matched), edge_info(&hessian, poses[a].theta, config.match_points / points.len() as f64)))
}

/// The front end's matcher settings for a loop match: priors as wide as the local
/// window, since where the path has the node is in doubt, but of poses that fit
/// alike (along a corridor) the nearest wins.
fn match_search(lodometry: &LodometryConfig, config: &LoopsConfig) -> LodometryConfig {
    LodometryConfig {
        prior_translation_sigma_m: config.window_m.max(0.1),
        prior_rotation_sigma_rad: config.window_rad.max(0.01),
        ..lodometry.clone()
    }
}

/// The scan's end points a loop match uses (those within MATCH_RANGE_M), if enough.
fn match_points(scan: &PathScan, lodometry: &LodometryConfig) -> Option<Vec<(f64, f64)>> {
    let points: Vec<(f64, f64)> = scan.points_in_robot.iter().copied().filter(|p| p.0.hypot(p.1) <= MATCH_RANGE_M).collect();
    (points.len() >= lodometry.min_match_points).then_some(points)
}

/// The end points of scans `indices` in the world frame (at `poses`), those within
/// `reach` of `centre` on either axis.
fn world_scans(
    path: &[PathScan],
    poses: &[Pose2],
    indices: impl Iterator<Item = usize>,
    centre: &Pose2,
    reach: f64,
) -> Vec<Vec<(f64, f64)>> {
    indices
        .map(|i| {
            let to_world = poses[i].transform();
            path[i]
                .points_in_robot
                .iter()
                .map(|&(x, y)| to_world.apply(x, y))
                .filter(|&(x, y)| (x - centre.x).abs() <= reach && (y - centre.y).abs() <= reach)
                .collect()
        })
        .collect()
}

/// The bounds of some points and of `around`.
fn bounds(points: &mut dyn Iterator<Item = (f64, f64)>, around: &Pose2) -> (f64, f64, f64, f64) {
    points.fold((around.x, around.y, around.x, around.y), |(x0, y0, x1, y1), (x, y)| (x0.min(x), y0.min(y), x1.max(x), y1.max(y)))
}

/// A field over `area` and `pad` around it, drawn with the scans' points there.
fn draw_field(
    scans: &[Vec<(f64, f64)>],
    resolution_m: f64,
    max_distance_m: f64,
    sigma_m: f64,
    area: (f64, f64, f64, f64),
    pad: f64,
    max_gap_m: f64,
) -> SurfaceField {
    let (x0, y0, x1, y1) = (area.0 - pad, area.1 - pad, area.2 + pad, area.3 + pad);
    let mut field = SurfaceField::new(resolution_m, max_distance_m, sigma_m);
    field.reset(x0, y0, x1, y1);
    let inside = |&(x, y): &(f64, f64)| x >= x0 && x <= x1 && y >= y0 && y <= y1;
    for scan in scans {
        let kept: Vec<(f64, f64)> = scan.iter().copied().filter(inside).collect();
        field.stamp_polyline(&kept, max_gap_m);
    }
    field
}

/// The coarse search's field over the scans, with room around them for every end
/// point's window (`window_m`).
fn coarse_field(scans: &[Vec<(f64, f64)>], predicted: &Pose2, window_m: f64, lodometry: &LodometryConfig) -> SurfaceField {
    let area = bounds(&mut scans.iter().flatten().copied(), predicted);
    let coarse_distance = 2.0 * COARSE_RESOLUTION_M;
    let pad = window_m + coarse_distance + COARSE_RESOLUTION_M;
    draw_field(scans, COARSE_RESOLUTION_M, coarse_distance, COARSE_RESOLUTION_M, area, pad, lodometry.segment_max_gap_m)
}

/// The fine match near the coarse search's pose `found`, against a fine field drawn
/// only where the scan's end points fall: the matched world pose and the match's
/// information about it (world frame), if it fits well enough (`min_quality`).
fn fine_match(
    scans: &[Vec<(f64, f64)>],
    points: &[(f64, f64)],
    search_points: &[(f64, f64)],
    found: &Pose2,
    search: &LodometryConfig,
    lodometry: &LodometryConfig,
    config: &LoopsConfig,
) -> Option<(Pose2, Mat3)> {
    let near = SearchWindow { linear_m: COARSE_RESOLUTION_M, angular_rad: COARSE_ANGLE_STEP_RAD };
    let to_world = found.transform();
    let area = bounds(&mut points.iter().map(|&(x, y)| to_world.apply(x, y)), found);
    let fine_distance = lodometry.field_max_distance_m;
    let pad = near.linear_m + near.angular_rad * MATCH_RANGE_M + fine_distance + lodometry.resolution_m;
    let fine =
        draw_field(scans, lodometry.resolution_m, fine_distance, lodometry.score_sigma_m, area, pad, lodometry.segment_max_gap_m);
    let result = match_scan(&fine, points, search_points, found, near, search);
    if result.quality < config.min_quality {
        return None;
    }
    let matched = result.world_from_robot;
    let (hessian, _) = normal_equations(&fine, points, &matched, lodometry.refine_residual_scale_m)?;
    Some((matched, hessian))
}

/// A match's information about node b's world pose (`hessian_world`, scaled), as
/// information about the residual of an edge from a node of heading `theta_a`,
/// which is expressed in that node's frame.
fn edge_info(hessian_world: &Mat3, theta_a: f64, scale: f64) -> Mat3 {
    let (s, c) = theta_a.sin_cos();
    let rot = [[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]];
    let mut info = mul(&mul(&rot, hessian_world), &transpose(&rot));
    for row in info.iter_mut() {
        for v in row.iter_mut() {
            *v *= scale;
        }
    }
    info
}

/// The wide search: loops that came back farther off than the local passes reach
/// (issue 21). A node b is matched against the map of every eligible node a (as
/// `candidates` has them: earlier enough of its own robot, or of another) that the
/// graph ties to it only through more than `wide_min_graph_m` of travel d and that
/// lies within reach(d) = max_distance_m + wide_window_per_m · d (at most
/// `wide_max_window_m`) where the path has them; the window is as wide as the
/// largest reach, its heading window grows alike. Branch and bound finds the best
/// pose of that window; it counts only if no place `wide_exclusion_m` away scores
/// within `wide_margin` of it (a corridor that fits anywhere along itself does not
/// count), and the fine match must then fit (`min_quality`). The edge goes to the
/// node a nearest the matched pose. A group of `wide_verify` such matches at nodes
/// in a row, every second node of one chain, that agree on where the path belongs
/// is taken; one that does not agree is not. (A node with no far nodes to match
/// against does not break the row; one whose match failed does.)
struct WideSearch<'a> {
    path: &'a [PathScan<'a>],
    chain_of: &'a [usize],
    poses: &'a [Pose2],
    travel: &'a [f64],
    keys: &'a [usize],
    lodometry: &'a LodometryConfig,
    config: &'a LoopsConfig,
}

/// Nodes matched side by side per round of the wide search.
const WIDE_BATCH: usize = 16;
/// Wide matches agree when their corrections, applied to the later node, differ
/// by at most this much.
const WIDE_AGREE_M: f64 = 0.5;
const WIDE_AGREE_RAD: f64 = 0.05;
/// The wide search does not look at poses whose mean coarse score is below this.
const WIDE_MIN_SCORE: f64 = 0.3;

impl WideSearch<'_> {
    /// The first group of agreeing matches at nodes from `from` on, the node to go
    /// on from, and how many nodes were matched.
    fn next_group(&self, graph: &[Edge], from: usize, parallel: bool) -> (Option<Vec<Edge>>, usize, usize) {
        let config = self.config;
        let k = self.keys.len();
        // The graph's travel between nodes: along the chains, none across a loop or
        // an encounter edge.
        let mut adjacent: Vec<Vec<(usize, f64)>> = vec![Vec::new(); k];
        for e in graph {
            let w = if e.robust { 0.0 } else { (self.travel[self.keys[e.b]] - self.travel[self.keys[e.a]]).abs() };
            adjacent[e.a].push((e.b, w));
            adjacent[e.b].push((e.a, w));
        }
        let bucket_m = config.wide_max_window_m.max(1.0);
        let bucket = |p: &Pose2| ((p.x / bucket_m).floor() as i64, (p.y / bucket_m).floor() as i64);
        let mut buckets: std::collections::HashMap<(i64, i64), Vec<usize>> = std::collections::HashMap::new();
        for (ka, &a) in self.keys.iter().enumerate() {
            buckets.entry(bucket(&self.poses[a])).or_default().push(ka);
        }
        let nodes: Vec<usize> = (from..k).filter(|kb| kb % 2 == 0).collect();
        let mut tried = 0;
        let mut run: Vec<(usize, Pose2, Edge)> = Vec::new();
        for batch in nodes.chunks(WIDE_BATCH) {
            let search = |&kb: &usize| self.match_wide(&adjacent, &buckets, &bucket, kb);
            let found: Vec<(bool, Option<(Pose2, Edge)>)> =
                if parallel { batch.par_iter().map(search).collect() } else { batch.iter().map(search).collect() };
            for (&kb, (searched, hit)) in batch.iter().zip(found) {
                tried += usize::from(searched);
                let Some((matched, edge)) = hit else {
                    if searched {
                        run.clear();
                    }
                    continue;
                };
                let b = self.keys[kb];
                let agrees = run.last().is_some_and(|&(kl, m, _)| {
                    let l = self.keys[kl];
                    let (then, now) = (m * self.poses[l].inverse() * self.poses[b], matched);
                    self.chain_of[l] == self.chain_of[b]
                        && (then.x - now.x).hypot(then.y - now.y) <= WIDE_AGREE_M
                        && normalize_angle(then.theta - now.theta).abs() <= WIDE_AGREE_RAD
                });
                if !agrees {
                    run.clear();
                }
                run.push((kb, matched, edge));
                if run.len() >= config.wide_verify as usize {
                    return (Some(run.into_iter().map(|r| r.2).collect()), kb + 1, tried);
                }
            }
        }
        (None, k, tried)
    }

    /// Node kb's wide match: whether it had a map to match against, and the
    /// matched world pose with its edge, if it counts.
    fn match_wide(
        &self,
        adjacent: &[Vec<(usize, f64)>],
        buckets: &std::collections::HashMap<(i64, i64), Vec<usize>>,
        bucket: &dyn Fn(&Pose2) -> (i64, i64),
        kb: usize,
    ) -> (bool, Option<(Pose2, Edge)>) {
        let config = self.config;
        let (b, pb) = (self.keys[kb], self.poses[self.keys[kb]]);
        let reach = |d: f64| (config.max_distance_m + config.wide_window_per_m * d).min(config.wide_max_window_m);
        // The nodes near enough for the widest reach, then their graph travel: the
        // search through the graph stops once it has them all.
        let (cx, cy) = bucket(&pb);
        let mut near: Vec<usize> = Vec::new();
        for (dx, dy) in (-1..=1).flat_map(|dx| (-1..=1).map(move |dy| (dx, dy))) {
            for &ka in buckets.get(&(cx + dx, cy + dy)).map_or(&[][..], |v| v.as_slice()) {
                let a = self.keys[ka];
                let same = self.chain_of[a] == self.chain_of[b];
                let pa = self.poses[a];
                if same
                    && (ka >= kb
                        || self.path[b].stamp_secs - self.path[a].stamp_secs < config.min_separation_s
                        || self.travel[b] - self.travel[a] < config.min_travel_m)
                    || (pa.x - pb.x).hypot(pa.y - pb.y) > config.wide_max_window_m
                {
                    continue;
                }
                near.push(ka);
            }
        }
        if near.is_empty() {
            return (false, None);
        }
        let limit = (config.wide_max_window_m - config.max_distance_m) / config.wide_window_per_m.max(1e-9);
        let graph = graph_travel(adjacent, kb, limit, &near);
        let mut map_nodes: Vec<usize> = Vec::new();
        let mut window = (0.0f64, 0.0f64);
        for ka in near {
            let d = graph[ka];
            let pa = self.poses[self.keys[ka]];
            if d < config.wide_min_graph_m || (pa.x - pb.x).hypot(pa.y - pb.y) > reach(d) {
                continue;
            }
            map_nodes.push(ka);
            let d = d.min(1e9);
            window.0 = window.0.max(reach(d));
            window.1 = window.1.max((config.window_rad + config.wide_window_rad_per_m * d).min(config.wide_max_window_rad));
        }
        if map_nodes.is_empty() {
            return (false, None);
        }
        let Some(points) = match_points(&self.path[b], self.lodometry) else { return (false, None) };
        let search_points = every_nth(&points, SEARCH_POINTS);
        map_nodes.sort_unstable();
        let scans =
            world_scans(self.path, self.poses, map_nodes.iter().map(|&ka| self.keys[ka]), &pb, MATCH_RANGE_M + window.0 + 1.0);
        let window = SearchWindow { linear_m: window.0, angular_rad: window.1 };
        let coarse = coarse_field(&scans, &pb, window.linear_m, self.lodometry);
        let Some(wide) = branch_and_bound_search(
            &coarse,
            &search_points,
            &pb,
            window,
            COARSE_ANGLE_STEP_RAD,
            WIDE_MIN_SCORE,
            config.wide_exclusion_m,
            1.0 - config.wide_margin,
        ) else {
            return (true, None);
        };
        if wide.runner_up.is_some() {
            return (true, None);
        }
        let search = match_search(self.lodometry, config);
        let Some((matched, hessian)) =
            fine_match(&scans, &points, &search_points, &wide.world_from_robot, &search, self.lodometry, config)
        else {
            return (true, None);
        };
        let nearest = map_nodes.iter().copied().min_by(|&i, &j| {
            let (pi, pj) = (self.poses[self.keys[i]], self.poses[self.keys[j]]);
            (pi.x - matched.x).hypot(pi.y - matched.y).total_cmp(&(pj.x - matched.x).hypot(pj.y - matched.y)).then(i.cmp(&j))
        });
        let Some(ka) = nearest else { return (true, None) };
        let pa = self.poses[self.keys[ka]];
        let info = edge_info(&hessian, pa.theta, config.match_points / points.len() as f64);
        (true, Some((matched, Edge { a: ka, b: kb, z: pa.between(&matched), info, robust: true })))
    }
}

/// The graph's travel from node `from` to each node, infinite beyond `limit`:
/// Dijkstra's search, which stops once it has every node of `wanted` (the others
/// it has not reached by then read infinite too).
fn graph_travel(adjacent: &[Vec<(usize, f64)>], from: usize, limit: f64, wanted: &[usize]) -> Vec<f64> {
    use std::cmp::Reverse;
    use std::collections::BinaryHeap;
    /// Travel ordered by `total_cmp`, for the heap.
    struct Travel(f64);
    impl PartialEq for Travel {
        fn eq(&self, other: &Self) -> bool {
            self.cmp(other).is_eq()
        }
    }
    impl Eq for Travel {}
    impl PartialOrd for Travel {
        fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
            Some(self.cmp(other))
        }
    }
    impl Ord for Travel {
        fn cmp(&self, other: &Self) -> std::cmp::Ordering {
            self.0.total_cmp(&other.0)
        }
    }
    let mut travel = vec![f64::INFINITY; adjacent.len()];
    let mut done = vec![false; adjacent.len()];
    let mut is_wanted = vec![false; adjacent.len()];
    let mut left = 0;
    for &w in wanted {
        left += usize::from(!is_wanted[w]);
        is_wanted[w] = true;
    }
    // Tentative travel until a node is done; a node goes on the heap again only
    // for a shorter one.
    travel[from] = 0.0;
    let mut heap = BinaryHeap::new();
    heap.push(Reverse((Travel(0.0), from)));
    while let Some(Reverse((Travel(d), node))) = heap.pop() {
        if d > limit {
            break;
        }
        if done[node] {
            continue;
        }
        done[node] = true;
        if is_wanted[node] {
            left -= 1;
            if left == 0 {
                break;
            }
        }
        for &(next, w) in &adjacent[node] {
            if !done[next] && d + w < travel[next] {
                travel[next] = d + w;
                heap.push(Reverse((Travel(d + w), next)));
            }
        }
    }
    // What is not done is beyond the limit, or was not needed.
    for (t, done) in travel.iter_mut().zip(done) {
        if !done {
            *t = f64::INFINITY;
        }
    }
    travel
}

/// One Gauss-Newton step for all nodes (the `held` ones fixed), or None if the
/// system is singular.
fn gauss_newton_step(nodes: &[Pose2], edges: &[Edge], held: &[usize]) -> Option<Vec<[f64; 3]>> {
    let k = nodes.len();
    let mut diag = vec![ZERO3; k];
    let mut upper = vec![ZERO3; k];
    let mut others: Vec<(usize, usize, Mat3)> = Vec::new();
    let mut rhs = vec![[0.0f64; 3]; k];
    for e in edges {
        let (r, ja, jb) = residual(nodes, e);
        let mut info = e.info;
        if e.robust {
            let chi2 = dot(&r, &mat_vec(&info, &r));
            let w = 1.0 / (1.0 + chi2 / CAUCHY_SCALE2);
            for row in info.iter_mut() {
                for v in row.iter_mut() {
                    *v *= w;
                }
            }
        }
        let (jat_o, jbt_o) = (mul(&transpose(&ja), &info), mul(&transpose(&jb), &info));
        add_to(&mut diag[e.a], &mul(&jat_o, &ja));
        add_to(&mut diag[e.b], &mul(&jbt_o, &jb));
        let off = mul(&jat_o, &jb);
        let (ga, gb) = (mat_vec(&jat_o, &r), mat_vec(&jbt_o, &r));
        for d in 0..3 {
            rhs[e.a][d] -= ga[d];
            rhs[e.b][d] -= gb[d];
        }
        if e.b == e.a + 1 {
            add_to(&mut upper[e.a], &off);
        } else if e.a == e.b + 1 {
            add_to(&mut upper[e.b], &transpose(&off));
        } else if e.a < e.b {
            others.push((e.a, e.b, off));
        } else {
            others.push((e.b, e.a, transpose(&off)));
        }
    }
    // The held nodes: a stiff prior on each fixes its part's free frame.
    for &h in held {
        for (d, row) in diag[h].iter_mut().enumerate() {
            row[d] += 1e12;
        }
    }
    let system = BlockSystem { diag, upper, others };
    let mut step = system.solve(&rhs)?;
    for &h in held {
        step[h] = [0.0; 3];
    }
    Some(step)
}

/// A symmetric block matrix: block-tridiagonal (`diag`, `upper[q]` = block (q, q+1))
/// plus blocks (a, b), a < b + 1.
struct BlockSystem {
    diag: Vec<Mat3>,
    upper: Vec<Mat3>,
    others: Vec<(usize, usize, Mat3)>,
}

impl BlockSystem {
    fn apply(&self, v: &[[f64; 3]]) -> Vec<[f64; 3]> {
        let k = v.len();
        let mut out = vec![[0.0f64; 3]; k];
        for q in 0..k {
            let mut o = mat_vec(&self.diag[q], &v[q]);
            if q + 1 < k {
                add_vec(&mut o, &mat_vec(&self.upper[q], &v[q + 1]));
            }
            if q > 0 {
                add_vec(&mut o, &mat_vec(&transpose(&self.upper[q - 1]), &v[q - 1]));
            }
            out[q] = o;
        }
        for &(a, b, ref m) in &self.others {
            let (x, y) = (mat_vec(m, &v[b]), mat_vec(&transpose(m), &v[a]));
            add_vec(&mut out[a], &x);
            add_vec(&mut out[b], &y);
        }
        out
    }

    /// Conjugate gradients, preconditioned by the exact solve of the
    /// block-tridiagonal part (the path's chain), so only the loops are iterated.
    fn solve(&self, rhs: &[[f64; 3]]) -> Option<Vec<[f64; 3]>> {
        let k = rhs.len();
        // Block LDLᵀ of the tridiagonal part: S_q = D_q − U_{q−1}ᵀ S_{q−1}⁻¹ U_{q−1}.
        let mut s_inv = Vec::with_capacity(k);
        for q in 0..k {
            let mut s = self.diag[q];
            if q > 0 {
                let u = &self.upper[q - 1];
                let m = mul(&mul(&transpose(u), &s_inv[q - 1]), u);
                for (i, row) in s.iter_mut().enumerate() {
                    for (j, v) in row.iter_mut().enumerate() {
                        *v -= m[i][j];
                    }
                }
            }
            s_inv.push(inverse3(&s)?);
        }
        let precondition = |r: &[[f64; 3]]| -> Vec<[f64; 3]> {
            let mut y = r.to_vec();
            for q in 1..k {
                let t = mat_vec(&transpose(&self.upper[q - 1]), &mat_vec(&s_inv[q - 1], &y[q - 1]));
                for d in 0..3 {
                    y[q][d] -= t[d];
                }
            }
            let mut x = vec![[0.0f64; 3]; k];
            for q in (0..k).rev() {
                let mut t = y[q];
                if q + 1 < k {
                    let u = mat_vec(&self.upper[q], &x[q + 1]);
                    for d in 0..3 {
                        t[d] -= u[d];
                    }
                }
                x[q] = mat_vec(&s_inv[q], &t);
            }
            x
        };
        let norm2 = |v: &[[f64; 3]]| v.iter().map(|x| dot(x, x)).sum::<f64>();
        let inner = |a: &[[f64; 3]], b: &[[f64; 3]]| a.iter().zip(b).map(|(x, y)| dot(x, y)).sum::<f64>();
        let b2 = norm2(rhs);
        let mut x = precondition(rhs);
        if self.others.is_empty() || b2 == 0.0 {
            return Some(x);
        }
        let hx = self.apply(&x);
        let mut r: Vec<[f64; 3]> = rhs.iter().zip(&hx).map(|(b, h)| [b[0] - h[0], b[1] - h[1], b[2] - h[2]]).collect();
        let mut z = precondition(&r);
        let mut p = z.clone();
        let mut rz = inner(&r, &z);
        for _ in 0..CG_ITERATIONS {
            if norm2(&r) <= 1e-12 * b2 {
                break;
            }
            let hp = self.apply(&p);
            let php = inner(&p, &hp);
            if php.is_nan() || php <= 0.0 {
                break;
            }
            let alpha = rz / php;
            for q in 0..k {
                for d in 0..3 {
                    x[q][d] += alpha * p[q][d];
                    r[q][d] -= alpha * hp[q][d];
                }
            }
            z = precondition(&r);
            let rz_next = inner(&r, &z);
            let beta = rz_next / rz;
            rz = rz_next;
            for q in 0..k {
                for d in 0..3 {
                    p[q][d] = z[q][d] + beta * p[q][d];
                }
            }
        }
        x.iter().all(|v| v.iter().all(|c| c.is_finite())).then_some(x)
    }
}

fn mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut out = ZERO3;
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    out
}

fn transpose(a: &Mat3) -> Mat3 {
    let mut out = ZERO3;
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = a[j][i];
        }
    }
    out
}

fn mat_vec(a: &Mat3, v: &[f64; 3]) -> [f64; 3] {
    [dot(&a[0], v), dot(&a[1], v), dot(&a[2], v)]
}

fn dot(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn add_to(a: &mut Mat3, b: &Mat3) {
    for i in 0..3 {
        for j in 0..3 {
            a[i][j] += b[i][j];
        }
    }
}

fn add_vec(a: &mut [f64; 3], b: &[f64; 3]) {
    for d in 0..3 {
        a[d] += b[d];
    }
}

pub(crate) fn inverse3(m: &Mat3) -> Option<Mat3> {
    let c00 = m[1][1] * m[2][2] - m[1][2] * m[2][1];
    let c01 = m[1][2] * m[2][0] - m[1][0] * m[2][2];
    let c02 = m[1][0] * m[2][1] - m[1][1] * m[2][0];
    let det = m[0][0] * c00 + m[0][1] * c01 + m[0][2] * c02;
    if !det.is_finite() || det.abs() < 1e-300 {
        return None;
    }
    let inv_det = 1.0 / det;
    Some([
        [c00 * inv_det, (m[0][2] * m[2][1] - m[0][1] * m[2][2]) * inv_det, (m[0][1] * m[1][2] - m[0][2] * m[1][1]) * inv_det],
        [c01 * inv_det, (m[0][0] * m[2][2] - m[0][2] * m[2][0]) * inv_det, (m[0][2] * m[1][0] - m[0][0] * m[1][2]) * inv_det],
        [c02 * inv_det, (m[0][1] * m[2][0] - m[0][0] * m[2][1]) * inv_det, (m[0][0] * m[1][1] - m[0][1] * m[1][0]) * inv_det],
    ])
}

#[cfg(test)]
mod tests_support {
    use super::*;

    /// A wall from one end point to the other.
    pub type Wall = ((f64, f64), (f64, f64));

    /// A ring corridor 2 m wide around a 16 × 8 m block.
    pub fn walls() -> Vec<Wall> {
        let rect = |x0: f64, y0: f64, x1: f64, y1: f64| {
            vec![((x0, y0), (x1, y0)), ((x1, y0), (x1, y1)), ((x1, y1), (x0, y1)), ((x0, y1), (x0, y0))]
        };
        let mut w = rect(-1.0, -1.0, 19.0, 11.0);
        w.extend(rect(1.0, 1.0, 17.0, 9.0));
        w
    }

    /// End points (robot frame) of 181 beams over 180° from `pose`.
    pub fn scan(pose: &Pose2, walls: &[Wall]) -> Vec<(f64, f64)> {
        (0..181)
            .filter_map(|k| {
                let phi = -std::f64::consts::FRAC_PI_2 + k as f64 * std::f64::consts::PI / 180.0;
                let (dx, dy) = ((pose.theta + phi).cos(), (pose.theta + phi).sin());
                let range = walls
                    .iter()
                    .filter_map(|&((ax, ay), (bx, by))| {
                        let (ex, ey) = (bx - ax, by - ay);
                        let den = dx * ey - dy * ex;
                        if den.abs() < 1e-12 {
                            return None;
                        }
                        let (wx, wy) = (ax - pose.x, ay - pose.y);
                        let t = (wx * ey - wy * ex) / den;
                        let u = (wx * dy - wy * dx) / den;
                        (t > 0.0 && (0.0..=1.0).contains(&u)).then_some(t)
                    })
                    .fold(f64::INFINITY, f64::min);
                (range < 20.0).then(|| (range * phi.cos(), range * phi.sin()))
            })
            .collect()
    }

    /// The corridor's centre line once around and 10 m on, 0.1 m a pose, turning in
    /// place at the corners.
    pub fn true_path() -> Vec<Pose2> {
        let mut out = vec![Pose2::new(0.0, 0.0, 0.0)];
        let legs = [18.0, 10.0, 18.0, 10.0, 10.0];
        for (leg, &length) in legs.iter().enumerate() {
            for _ in 0..(length / 0.1) as usize {
                let last = *out.last().unwrap();
                out.push(last * Pose2::new(0.1, 0.0, 0.0));
            }
            if leg + 1 < legs.len() {
                for _ in 0..5 {
                    let last = *out.last().unwrap();
                    out.push(last * Pose2::new(0.0, 0.0, std::f64::consts::FRAC_PI_2 / 5.0));
                }
            }
        }
        out
    }

    /// The path at `poses` with `scans`, one every 0.1 s.
    pub fn path_of<'a>(poses: &[Pose2], scans: &'a [Vec<(f64, f64)>]) -> Vec<PathScan<'a>> {
        poses
            .iter()
            .zip(scans)
            .enumerate()
            .map(|(i, (&pose, points))| PathScan {
                world_from_robot: pose,
                odom_from_robot: None,
                stamp_secs: i as f64 * 0.1,
                points_in_robot: points,
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::tests_support::*;
    use super::*;

    #[test]
    fn graph_travel_is_the_shortest_travel_to_every_wanted_node() {
        // Random graphs whose edges weigh 0 (loops, encounters) or a travel, against
        // relaxing every edge until nothing changes: the search's early stop and its
        // pruned heap must give each wanted node the same travel, or infinity
        // beyond the limit.
        use rand::{Rng, SeedableRng};
        let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
        for _ in 0..200 {
            let n = rng.gen_range(2..40);
            let mut adjacent: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n];
            for _ in 0..rng.gen_range(0..3 * n) {
                let (a, b) = (rng.gen_range(0..n), rng.gen_range(0..n));
                let w = if rng.gen_bool(0.4) { 0.0 } else { rng.gen_range(0.0..10.0) };
                adjacent[a].push((b, w));
                adjacent[b].push((a, w));
            }
            let from = rng.gen_range(0..n);
            let limit = rng.gen_range(0.0..30.0);
            let mut want = vec![f64::INFINITY; n];
            want[from] = 0.0;
            loop {
                let mut changed = false;
                for a in 0..n {
                    for &(b, w) in &adjacent[a] {
                        if want[a] + w < want[b] {
                            want[b] = want[a] + w;
                            changed = true;
                        }
                    }
                }
                if !changed {
                    break;
                }
            }
            let wanted: Vec<usize> = (0..n).filter(|_| rng.gen_bool(0.3)).collect();
            let got = graph_travel(&adjacent, from, limit, &wanted);
            for &w in &wanted {
                let want = if want[w] <= limit { want[w] } else { f64::INFINITY };
                assert_eq!(got[w], want, "node {w} of {n}, from {from}, limit {limit}");
            }
        }
    }

    fn error_at_revisit(path: &[Pose2], truth: &[Pose2], i: usize) -> (f64, f64) {
        let e = truth[0].between(&truth[i]).between(&path[0].between(&path[i]));
        (e.translation_norm(), e.theta.abs())
    }

    #[test]
    fn a_drifted_loop_is_closed() {
        let walls = walls();
        let truth = true_path();
        let scans: Vec<Vec<(f64, f64)>> = truth.iter().map(|p| scan(p, &walls)).collect();
        // The path's heading drifts by 0.05° per metre and it counts 2% too much
        // travel: half a metre off where it comes back.
        let mut drifted = vec![truth[0]];
        for i in 1..truth.len() {
            let step = truth[i - 1].between(&truth[i]);
            let long = Pose2::new(step.x * 1.02, step.y * 1.02, step.theta);
            let bend = Pose2::new(0.0, 0.0, 0.05f64.to_radians() * step.translation_norm());
            drifted.push(*drifted.last().unwrap() * long * bend);
        }
        let path = path_of(&drifted, &scans);
        let (closed, stats) = close_loops(&path, &LodometryConfig::default(), &LoopsConfig::default(), true);
        let (serial, _) = close_loops(&path, &LodometryConfig::default(), &LoopsConfig::default(), false);
        assert_eq!(closed, serial, "parallel and serial matching give the same poses");
        assert_eq!(closed.len(), path.len());
        assert_eq!(closed[0], drifted[0]);
        assert!(stats.loop_edges >= 3, "{stats:?}");
        // Back at the start (after the last turn), the whole error is seen and gone.
        let back = truth.len() - 1 - 100;
        let (before, before_rad) = error_at_revisit(&drifted, &truth, back);
        let (after, after_rad) = error_at_revisit(&closed, &truth, back);
        assert!(before > 0.4 && before_rad > 0.04, "the test's drift is too small: {before} m, {before_rad} rad");
        assert!(after < 0.06 && after_rad < 0.01, "{before:.3} m before, {after:.3} m / {after_rad:.4} rad after; {stats:?}");
        // 5 m on along the corridor, where only the walls beside it are seen: the
        // error across it and in heading is gone (along it, the corridor cannot tell).
        let on = back + 50;
        let across = |p: &[Pose2]| truth[0].between(&truth[on]).between(&p[0].between(&p[on]));
        let (e0, e1) = (across(&drifted), across(&closed));
        assert!(e0.y.abs() > 0.1 && e0.theta.abs() > 0.04, "{e0:?}");
        assert!(e1.y.abs() < 0.03 && e1.theta.abs() < 0.01, "{e0:?} before, {e1:?} after");
    }

    #[test]
    fn the_motion_edges_follow_the_front_end_where_it_is_given() {
        // The path jumps 0.3 m sideways halfway round (a resampling of the filter
        // onto a particle beside it); the front end's poses are the truth. The loops
        // found where the path comes back tell the graph that the jump is wrong.
        let walls = walls();
        let truth = true_path();
        let scans: Vec<Vec<(f64, f64)>> = truth.iter().map(|p| scan(p, &walls)).collect();
        let jump = 280;
        let jumped: Vec<Pose2> =
            truth.iter().enumerate().map(|(i, p)| if i < jump { *p } else { Pose2::new(p.x, p.y + 0.3, p.theta) }).collect();
        // (Without the shape edges, which keep some of the jump.)
        let config = LoopsConfig { shape_edge_m: 0.0, ..LoopsConfig::default() };
        let worst_away_from_the_jump = |front_end: bool| {
            let mut path = path_of(&jumped, &scans);
            if front_end {
                for (scan, pose) in path.iter_mut().zip(&truth) {
                    scan.odom_from_robot = Some(*pose);
                }
            }
            let (closed, stats) = close_loops(&path, &LodometryConfig::default(), &config, false);
            assert!(stats.loop_edges >= 3, "{stats:?}");
            closed
                .iter()
                .zip(&truth)
                .enumerate()
                .filter(|(i, _)| i.abs_diff(jump) > 10)
                .map(|(_, (c, t))| (c.x - t.x).hypot(c.y - t.y))
                .fold(0.0f64, f64::max)
        };
        // Along the path's own motion the jump stays in the graph, spread over the
        // ring; along the front end's, the path is put back onto the truth.
        let (path_only, front_end) = (worst_away_from_the_jump(false), worst_away_from_the_jump(true));
        assert!(path_only > 0.15, "{path_only:.3} m");
        assert!(front_end < 0.05, "{front_end:.3} m with the front end, {path_only:.3} m without");
    }

    #[test]
    fn a_loop_that_came_back_metres_off_is_closed_by_the_wide_search() {
        // The ring with three pillars by the walls, so that a scan fits one place
        // along the corridors, not every place alike.
        let mut walls = walls();
        for (x, y) in [(5.0, -0.9), (-0.9, 5.0), (12.0, -0.9)] {
            let (x1, y1) = (x + 0.8, y + 0.6);
            walls.extend([((x, y), (x1, y)), ((x1, y), (x1, y1)), ((x1, y1), (x, y1)), ((x, y1), (x, y))]);
        }
        let truth = true_path();
        let scans: Vec<Vec<(f64, f64)>> = truth.iter().map(|p| scan(p, &walls)).collect();
        // Heading drift of 0.3° per metre: it comes back 3 m and 17° off, beyond
        // `max_distance_m`, and more turned than the default heading window allows
        // for its 56 m (so the test widens it).
        let mut drifted = vec![truth[0]];
        for i in 1..truth.len() {
            let step = truth[i - 1].between(&truth[i]);
            let bend = Pose2::new(0.0, 0.0, 0.3f64.to_radians() * step.translation_norm());
            drifted.push(*drifted.last().unwrap() * step * bend);
        }
        let path = path_of(&drifted, &scans);
        let back = truth.len() - 1 - 100;
        let (before, _) = error_at_revisit(&drifted, &truth, back);
        let config = LoopsConfig { wide_window_rad_per_m: 0.006, wide_margin: 0.02, ..LoopsConfig::default() };
        assert!(before > config.max_distance_m, "the test's drift is too small: {before:.2} m");
        let narrow = LoopsConfig { wide_search: false, ..config.clone() };
        let (open, stats) = close_loops(&path, &LodometryConfig::default(), &narrow, true);
        assert_eq!(stats.wide_matches_tried, 0);
        let (still, _) = error_at_revisit(&open, &truth, back);
        assert!(still > 1.0, "without the wide search the loop stays open: {still:.2} m; {stats:?}");
        let (closed, stats) = close_loops(&path, &LodometryConfig::default(), &config, true);
        let (serial, _) = close_loops(&path, &LodometryConfig::default(), &config, false);
        assert_eq!(closed, serial, "parallel and serial matching give the same poses");
        assert!(stats.wide_edges >= config.wide_verify as usize, "{stats:?}");
        let (after, after_rad) = error_at_revisit(&closed, &truth, back);
        assert!(after < 0.1 && after_rad < 0.01, "{before:.2} m before, {after:.3} m / {after_rad:.4} rad after; {stats:?}");
    }

    #[test]
    fn a_path_without_loops_is_left_alone() {
        let walls = walls();
        let truth: Vec<Pose2> = true_path().into_iter().take(150).collect();
        let scans: Vec<Vec<(f64, f64)>> = truth.iter().map(|p| scan(p, &walls)).collect();
        let path = path_of(&truth, &scans);
        let (closed, stats) = close_loops(&path, &LodometryConfig::default(), &LoopsConfig::default(), true);
        assert_eq!(stats.loop_edges, 0);
        assert_eq!(closed, truth);
    }
}

#[cfg(test)]
mod team_tests {
    use super::tests_support::*;
    use super::*;

    #[test]
    fn a_robot_put_in_the_map_off_by_a_bad_join_is_moved_into_place() {
        // Robot A drives the ring's first half, robot B the rest; B entered the map
        // 0.3 m and 2° off (a noisy join). Its scans match A's map where the paths
        // meet and where B comes back past A's start: B moves onto the truth.
        let walls = walls();
        let truth = true_path();
        let scans: Vec<Vec<(f64, f64)>> = truth.iter().map(|p| scan(p, &walls)).collect();
        let m = 300;
        // The error at B's first pose: 0.1 m along, 0.15 m across, 1.7° in heading.
        let off = truth[m] * Pose2::new(0.1, -0.15, 0.03) * truth[m].inverse();
        let b_poses: Vec<Pose2> = truth[m..].iter().map(|p| off * *p).collect();
        let a = path_of(&truth[..m], &scans[..m]);
        let b = path_of(&b_poses, &scans[m..]);
        let (closed, stats) = close_team_loops(&[&a, &b], &[], &LodometryConfig::default(), &LoopsConfig::default(), true);
        let before = b_poses.iter().zip(&truth[m..]).map(|(p, t)| (p.x - t.x).hypot(p.y - t.y)).fold(0.0, f64::max);
        assert!(before > 0.4, "the test's error is too small: {before:.3} m");
        assert!(stats.cross_robot_edges >= 3, "{stats:?}");
        assert_eq!(closed[0].len(), m);
        let worst = closed[1].iter().zip(&truth[m..]).map(|(p, t)| (p.x - t.x).hypot(p.y - t.y)).fold(0.0, f64::max);
        // Across the corridor and in heading B is back on the truth; along it the
        // walls cannot tell, and some of the error stays where no corner is in sight.
        let errors: Vec<Pose2> = closed[1].iter().zip(&truth[m..]).map(|(p, t)| t.between(p)).collect();
        let across = errors.iter().map(|e| e.y.abs()).fold(0.0, f64::max);
        let heading = errors.iter().map(|e| e.theta.abs()).fold(0.0, f64::max);
        assert!(across < 0.03 && heading < 0.005, "B {across:.3} m across, {heading:.4} rad off; {stats:?}");
        assert!(worst < before / 2.0, "B still {worst:.3} m off (was {before:.3}); {stats:?}");
        // A, the map's frame, gives a little along its corridors where B pulls.
        let worst_a = closed[0].iter().zip(&truth[..m]).map(|(p, t)| (p.x - t.x).hypot(p.y - t.y)).fold(0.0, f64::max);
        assert!(worst_a < worst, "A moved {worst_a:.3} m");
    }

    #[test]
    fn an_encounter_ties_two_robots_and_a_robot_tied_to_nothing_keeps_its_frame() {
        // Two short paths 30 m apart never overlap: no match ties them. An encounter
        // puts B where it says (B was 0.1 m from there); without one, B stays as it was.
        let walls = walls();
        let truth: Vec<Pose2> = true_path().into_iter().take(60).collect();
        let scans: Vec<Vec<(f64, f64)>> = truth.iter().map(|p| scan(p, &walls)).collect();
        let far = Pose2::new(30.0, 0.0, 0.0);
        let seen_from = |i: usize| truth[i].between(&(far * truth[i]));
        let b_poses: Vec<Pose2> = truth.iter().map(|p| far * *p).collect();
        let (a, b) = (path_of(&truth, &scans), path_of(&b_poses, &scans));
        let config = LoopsConfig::default();
        let (alone, stats) = close_team_loops(&[&a, &b], &[], &LodometryConfig::default(), &config, false);
        assert_eq!(stats.cross_robot_edges + stats.encounter_edges, 0);
        assert_eq!(alone[1], b_poses);
        // B's scan 10 seen from A's scan 10, 0.1 m nearer than the paths have it.
        let z = seen_from(10) * Pose2::new(-0.1, 0.0, 0.0);
        let seen = Relation { a: (0, 10), b: (1, 10), z, sigma_xy_m: 0.03, sigma_theta_rad: 0.02 };
        let (tied, stats) = close_team_loops(&[&a, &b], &[seen], &LodometryConfig::default(), &config, false);
        assert_eq!((stats.encounter_edges, stats.rejected_encounters), (1, 0), "{stats:?}");
        let got = z.between(&tied[0][10].between(&tied[1][10]));
        assert!(got.translation_norm() < 2e-3 && got.theta.abs() < 1e-3, "{got:?}");
        assert_eq!(tied[0], alone[0], "A holds the map's frame");
    }
}
