//! Node-id assignment at first boot: `tessera fleet discover`, and the discovery a command
//! runs for itself under `--first-boot`.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use tessera_host::fleet::FocalPlane;
use tessera_host::fleet::commission::CommissionConfig;
use tessera_host::fleet::discovery::{discover_segment, hex, read_uid_map};
use tessera_protocol::NodeId;

use crate::host_bus::Simulated;

/// Reply timeout of a discovery probe: a node answers a UID search from its receive handler,
/// within one frame time (~70 us at 1 Mbit/s), so 2 ms leaves room for retransmissions.
const PROBE_TIMEOUT: Duration = Duration::from_millis(2);

/// `tessera fleet discover`: finds every unassigned node by UID and gives it its id (from the
/// commissioning map `uid_map` where it lists the UID); returns the problems met.
pub(crate) fn discover(
    fp: &mut FocalPlane,
    uid_map: Option<String>,
    write_map: Option<String>,
) -> Result<usize> {
    let maps = match &uid_map {
        Some(p) => {
            read_uid_map(&std::fs::read_to_string(p).with_context(|| format!("reading {p}"))?)
                .map_err(|e| anyhow::anyhow!("{p}: {e}"))?
        }
        None => BTreeMap::new(),
    };
    let reports = fp.fleet.each(|e| {
        let map: HashMap<[u8; 12], NodeId> = maps.get(&e.segment).cloned().unwrap_or_default();
        discover_segment(e, &map, &BTreeSet::new(), PROBE_TIMEOUT)
    });
    let mut out = String::from("uid,segment,module,board,positioner\n");
    let mut problems = 0;
    for (seg, r) in reports.into_iter().enumerate() {
        let r = r?;
        println!(
            "segment {seg}: {} nodes assigned ({} from the map) for the {} robots of the layout on \
             it, {} probes, {:.2} s of bus time",
            r.assigned.len(),
            r.assigned.iter().filter(|d| d.from_map).count(),
            fp.segment_nodes(seg).len(),
            r.probes,
            r.elapsed_s
        );
        for p in &r.problems {
            println!("  problem: {p}");
        }
        problems += r.problems.len();
        for d in &r.assigned {
            out.push_str(&format!(
                "{},{seg},{},{},{}\n",
                hex(&d.uid),
                d.node.module(),
                d.node.board(),
                d.node.positioner()
            ));
        }
    }
    if let Some(p) = write_map {
        std::fs::write(&p, out).with_context(|| format!("writing {p}"))?;
        println!("wrote {p}");
    }
    Ok(problems)
}

/// `--first-boot` on any command but `discover`: the nodes boot without ids, so discovery and
/// node-id assignment run first, with the ids of the simulation's board-test record (the
/// commissioning map a factory writes when it tests the boards), and the command proceeds on
/// the robots that took theirs. A robot of the layout that took none makes the command fail
/// here, with what discovery met as the cause, before anything else is sent. The robots still
/// have no datum: they refuse a move, saying so, until `tessera fleet datum`.
pub(crate) fn first_boot(sim: &Simulated, fp: &mut FocalPlane) -> Result<()> {
    let maps = match sim {
        Simulated::Twin(t) => t.board_test_record(),
        Simulated::Sim(s) => s.board_test_record(),
        Simulated::None => Vec::new(),
    };
    let reports = fp.fleet.each(|e| {
        let map = maps
            .get(usize::from(e.segment))
            .cloned()
            .unwrap_or_default();
        discover_segment(e, &map, &BTreeSet::new(), PROBE_TIMEOUT)
    });
    let (mut assigned, mut from_map, mut probes, mut bus_s) = (0, 0, 0, 0.0f64);
    let mut problems = Vec::new();
    let mut missing = Vec::new();
    for (seg, r) in reports.into_iter().enumerate() {
        let r = r.with_context(|| format!("first boot: discovery on segment {seg}"))?;
        let ids: BTreeSet<NodeId> = r.assigned.iter().map(|d| d.node).collect();
        missing.extend(
            fp.segment_nodes(seg)
                .iter()
                .filter(|(_, n)| !ids.contains(n))
                .map(|(robot, _)| *robot),
        );
        assigned += r.assigned.len();
        from_map += r.assigned.iter().filter(|d| d.from_map).count();
        probes += r.probes;
        bus_s = bus_s.max(r.elapsed_s);
        problems.extend(r.problems.iter().map(|p| format!("segment {seg}: {p}")));
    }
    let robots = fp.layout.robots.len();
    println!(
        "first boot: discovery and node-id assignment: {} of {robots} robots took their ids \
         ({assigned} nodes found by UID, {from_map} ids from the board-test record), {probes} \
         probes, {bus_s:.2} s of bus time; no datum yet",
        robots - missing.len().min(robots)
    );
    for p in problems.iter().take(20) {
        println!("  problem: {p}");
    }
    if let Some(first) = missing.first() {
        bail!(
            "first boot: {} of {robots} robots of the layout took no id in discovery (robot \
             {first} first; {}); nothing else was sent",
            missing.len(),
            if problems.is_empty() {
                "no node with its UID answered the search".to_string()
            } else {
                format!("{} problem(s), listed above", problems.len())
            }
        );
    }
    Ok(())
}

/// After [`first_boot`], for a command that needs datumed robots (`reconfigure`): the
/// commissioning a booted plane gets (backlash compensation on the twin, the sequenced datum);
/// returns how many robots failed it (they drop out of the command, each listed).
pub(crate) fn first_boot_datum(sim: &Simulated, fp: &mut FocalPlane) -> usize {
    let backlash_deg = match sim {
        Simulated::Twin(t) => Some(t.nominal_backlash_deg),
        _ => None,
    };
    let rep = fp.commission(&CommissionConfig {
        backlash_deg,
        ..CommissionConfig::default()
    });
    let failures = rep.failures();
    println!(
        "first boot: sequenced datum (alpha, then beta with the alphas aligned): {} of {} \
         robots ready, bus clock {:.1} s",
        rep.ok_count(),
        rep.robots.len(),
        rep.end_s
    );
    for (r, stage, why) in failures.iter().take(20) {
        println!("  robot {r} at {stage}: {why}");
    }
    if failures.len() > 20 {
        println!("  ... {} more", failures.len() - 20);
    }
    failures.len()
}
