//! What the commands write into the robot database about what the robots did: a
//! reconfiguration's record, its move history and the health counters it implies
//! (docs/database.md, "What the commands record").

use anyhow::Result;
use tessera_geometry::Point2;
use tessera_host::reconfig::{Accuracy, Failure, IterationReport, ReconfigReport, TimeSplit};
use tessera_store::{
    AccuracyStats, HealthDelta, IterationRecord, MoveBatch, MoveRecord, MoveSource,
    ReconfigurationRecord, Store, Timestamp,
};

/// What [`log_reconfiguration`] wrote.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Logged {
    /// The reconfiguration's id.
    pub(crate) reconfiguration: i64,
    /// Move batches (one per iteration).
    pub(crate) batches: usize,
    /// Moves.
    pub(crate) moves: usize,
    /// Robots whose health counters changed.
    pub(crate) robots_counted: usize,
}

fn count(n: usize) -> u32 {
    u32::try_from(n).unwrap_or(u32::MAX)
}

fn stats(a: &Accuracy) -> AccuracyStats {
    AccuracyStats {
        count: count(a.count),
        rms_um: a.rms_um,
        p90_um: a.p90_um,
        max_um: a.max_um,
        within: a.within,
    }
}

fn time(t: &TimeSplit) -> tessera_store::TimeSplit {
    tessera_store::TimeSplit {
        planning_s: t.planning_s,
        upload_s: t.upload_s,
        motion_s: t.motion_s,
        fvc_s: t.fvc_s,
        processing_s: t.processing_s,
    }
}

/// The record of `rep` (the store's mirror of the host's report).
pub(crate) fn reconfiguration_record(
    rep: &ReconfigReport,
    field: &str,
    started: Timestamp,
) -> ReconfigurationRecord {
    ReconfigurationRecord {
        started,
        layout: rep.layout.clone(),
        field: field.to_string(),
        robots: count(rep.robots),
        targeted: count(rep.targeted),
        tolerance_um: rep.tolerance_um,
        failures: count(rep.failures.len()),
        preload_s: rep.preload.map(|p| (p.planning_s, p.upload_s)),
        iterations: rep
            .iterations
            .iter()
            .map(|it| IterationRecord {
                index: count(it.index),
                moved: count(it.moved),
                held: count(it.held),
                wraps: count(it.wraps),
                failures: count(it.failures),
                measured: stats(&it.measured),
                truth: it.truth.as_ref().map(stats),
                time: time(&it.time),
            })
            .collect(),
    }
}

/// The moves of one iteration: every robot with a target, its commanded joints and approach,
/// where the loop saw it (none: not seen or out of the loop) and the residual, with the
/// compensation the firmware applied (if known).
pub(crate) fn iteration_moves(
    it: &IterationReport,
    targets: &[Option<Point2>],
    compensation: Option<&[[f64; 2]]>,
) -> Vec<MoveRecord> {
    it.poses
        .iter()
        .enumerate()
        .filter_map(|(r, pose)| {
            let target = targets.get(r).copied().flatten()?;
            let residual = pose
                .estimate_mm
                .map(|p| [(p.x_mm - target.x_mm) * 1e3, (p.y_mm - target.y_mm) * 1e3]);
            Some(MoveRecord {
                robot: r,
                target_mm: target,
                commanded: pose.commanded,
                measured_mm: pose.estimate_mm,
                residual_um: residual,
                approach_positive: pose.approach_positive,
                compensation_deg: compensation.and_then(|c| c.get(r).copied()),
            })
        })
        .collect()
}

/// What a failure's message says happened, for the health counters. The loop reports its
/// failures as sentences (`tessera_host::reconfig::Failure`); these are the forms its engine
/// writes: a collision or fault event's display, and a command's timeout.
fn failure_delta(f: &Failure) -> HealthDelta {
    let reason = f.reason.as_str();
    HealthDelta {
        collisions: u32::from(reason.starts_with("collision")),
        faults: u32::from(reason.starts_with("fault") || reason.starts_with("latched fault")),
        timeouts: u32::from(reason.contains("no reply after")),
        ..HealthDelta::default()
    }
}

/// Per robot, the health counts of a reconfiguration: a move for each iteration that
/// changed its commanded joints (the blind move counts for every robot with a target that
/// had a pose), a reversal for each axis whose approach direction changed between two
/// iterations, and its failure (collision, fault, timeout). Robots with nothing to count are
/// left out.
pub(crate) fn health_of(
    rep: &ReconfigReport,
    targets: &[Option<Point2>],
) -> Vec<(usize, HealthDelta)> {
    let mut d = vec![HealthDelta::default(); rep.robots];
    for (k, it) in rep.iterations.iter().enumerate() {
        let prev = k.checked_sub(1).and_then(|p| rep.iterations.get(p));
        for (r, pose) in it.poses.iter().enumerate() {
            let Some(delta) = d.get_mut(r) else { continue };
            let before = prev.and_then(|p| p.poses.get(r));
            let moved = match before {
                None => targets.get(r).copied().flatten().is_some(),
                Some(b) => b.commanded != pose.commanded,
            };
            delta.moves += u32::from(moved);
            if let Some(b) = before {
                for axis in 0..2 {
                    let (x, y) = (b.approach_positive[axis], pose.approach_positive[axis]);
                    delta.reversals += u32::from(moved && x.is_some() && y.is_some() && x != y);
                }
            }
        }
    }
    for f in &rep.failures {
        if let Some(delta) = d.get_mut(f.robot) {
            let e = failure_delta(f);
            delta.collisions += e.collisions;
            delta.faults += e.faults;
            delta.timeouts += e.timeouts;
        }
    }
    d.into_iter()
        .enumerate()
        .filter(|(_, x)| *x != HealthDelta::default())
        .collect()
}

/// Writes a reconfiguration into `store`: its record, one move batch per iteration (source
/// reconfiguration, `field`, the iteration's index) and the health counts.
pub(crate) fn log_reconfiguration(
    store: &mut Store,
    rep: &ReconfigReport,
    targets: &[Option<Point2>],
    compensation: Option<&[[f64; 2]]>,
    field: &str,
    started: Timestamp,
) -> Result<Logged> {
    let id = store.record_reconfiguration(&reconfiguration_record(rep, field, started))?;
    let at = Timestamp::now();
    let mut moves = 0;
    for it in &rep.iterations {
        let batch = MoveBatch {
            at,
            source: MoveSource::Reconfiguration,
            field: field.to_string(),
            iteration: count(it.index),
            reconfiguration: Some(id),
        };
        let rows = iteration_moves(it, targets, compensation);
        moves += rows.len();
        store.append_moves(&batch, &rows)?;
    }
    let health = health_of(rep, targets);
    store.add_health(at, &health)?;
    Ok(Logged {
        reconfiguration: id,
        batches: rep.iterations.len(),
        moves,
        robots_counted: health.len(),
    })
}

/// Per robot asked, the health counts of a fleet motion (`goto`, `play`, datum): a move (or
/// a datum result) each, and its collisions, faults and timeouts.
pub(crate) fn health_of_motion(
    rep: &tessera_host::fleet::motion::MotionReport,
    datum: bool,
) -> Vec<(usize, HealthDelta)> {
    use tessera_host::fleet::motion::Problem;
    rep.robots
        .iter()
        .map(|(r, m)| {
            let mut d = HealthDelta::default();
            if m.asked {
                match (datum, m.ok()) {
                    (false, _) => d.moves = 1,
                    (true, true) => d.datum_ok = 1,
                    (true, false) => d.datum_failed = 1,
                }
            }
            for p in &m.problems {
                match p {
                    Problem::Collided { .. } => d.collisions += 1,
                    Problem::Fault(_) => d.faults += 1,
                    Problem::Command(s) | Problem::NoReadBack(s)
                        if s.contains("no reply after") =>
                    {
                        d.timeouts += 1;
                    }
                    _ => {}
                }
            }
            (*r, d)
        })
        .filter(|(_, d)| *d != HealthDelta::default())
        .collect()
}

/// Every robot's firmware as it answers the identify command's version page (robots that do
/// not answer are left out: a timeout is not a version).
pub(crate) fn firmware_of(
    fp: &mut tessera_host::fleet::FocalPlane,
    seen: Timestamp,
) -> Vec<(usize, tessera_store::NodeFirmware)> {
    use tessera_protocol::{IdentifyPage, Identity, Reply, Request};
    let reqs: Vec<(usize, Request)> = (0..fp.layout.robots.len())
        .map(|r| {
            (
                r,
                Request::Identify {
                    page: IdentifyPage::Version,
                },
            )
        })
        .collect();
    fp.unicast(&reqs)
        .into_iter()
        .filter_map(|(r, a)| match a.ok()?.reply {
            Reply::Identity(Identity::Version {
                firmware,
                protocol,
                program,
            }) => Some((
                r,
                tessera_store::NodeFirmware {
                    firmware,
                    protocol,
                    program,
                    hardware_id: None,
                    seen,
                },
            )),
            _ => None,
        })
        .collect()
}
