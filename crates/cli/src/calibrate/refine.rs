//! Online refinement: every robot's calibration refitted from the moves its reconfigurations
//! logged since its last calibration that was not itself a refit (a campaign, an import, the
//! nominal one: the prior), all at once (`tessera_calibration::history`), written as a new
//! version with provenance `history` (`tessera calibrate --from-history`,
//! `tessera reconfigure --refine`; docs/calibration.md).

use std::collections::BTreeMap;

use anyhow::{Result, bail};
use tessera_calibration::{HistoryConfig, HistoryError, HistoryFit, refit_from_history};
use tessera_store::{Calibration, NewVersion, Store, Timestamp, VersionId};

/// What a refinement did, per robot.
#[derive(Debug, Default)]
pub(crate) struct Refinement {
    /// Refitted robots.
    pub(crate) fitted: Vec<(usize, HistoryFit)>,
    /// Robots with too few measured moves since their calibration (kept as they are).
    pub(crate) too_few: Vec<(usize, HistoryError)>,
    /// Robots whose fit failed (kept as they are, flagged for a campaign).
    pub(crate) failed: Vec<(usize, HistoryError)>,
    /// Robots not refitted because they may not be commanded (disabled, offline, broken
    /// fibre) or have no calibration.
    pub(crate) skipped: usize,
    /// The version written (`None`: nothing refitted, or a dry run).
    pub(crate) version: Option<VersionId>,
    /// Wall time of the reads, fits and write, s.
    pub(crate) wall_s: f64,
}

/// Options of one refinement.
pub(crate) struct RefineOptions<'a> {
    /// Tag of the new version.
    pub(crate) tag: Option<&'a str>,
    /// Note kept with it.
    pub(crate) note: &'a str,
    /// Write the version without making it current.
    pub(crate) no_current: bool,
    /// Fit and report only.
    pub(crate) dry_run: bool,
}

/// Provenance prefix of a refinement's version.
const HISTORY: &str = "history";

/// Robot `r`'s base for a refit: its newest calibration of the unit in place that did not
/// come from a refit (a campaign, an import, the nominal one), and when it was written. The
/// refit takes every move logged since, all at once, with that calibration as the prior: an
/// earlier refit's result is not a prior (its moves are in the data again), and one fit over
/// all the fields keeps the correlations a chain of refits would lose.
fn base_of(
    store: &Store,
    r: usize,
    versions: &BTreeMap<VersionId, (Timestamp, bool)>,
) -> Result<Option<(Calibration, Timestamp)>> {
    let base = store
        .calibration_history(r)?
        .into_iter()
        .filter(|c| c.archived.is_none())
        .filter_map(|c| {
            let (created, refit) = versions.get(&c.version).copied()?;
            (!refit).then_some((c.calibration, created))
        })
        .next_back();
    Ok(base)
}

/// Whether `moves` (newest first) hold one logged after robot `r`'s current calibration (a
/// refit with nothing new would write the same calibration again).
fn new_moves(
    store: &Store,
    r: usize,
    versions: &BTreeMap<VersionId, (Timestamp, bool)>,
    moves: &[tessera_store::StoredMove],
) -> Result<bool> {
    let current = store
        .current_calibration(r)?
        .and_then(|c| versions.get(&c.version).copied());
    Ok(match (current, moves.first()) {
        (_, None) => false,
        (Some((created, true)), Some(newest)) => newest.at > created,
        (_, Some(_)) => true,
    })
}

/// The compensation the firmware applies to robot `r` now: the newest logged one, else the
/// calibration's play (what commissioning writes for a fitted robot).
fn compensation_now(moves: &[tessera_store::StoredMove], cal: &Calibration) -> [f64; 2] {
    moves
        .iter()
        .find_map(|m| m.record.compensation_deg)
        .unwrap_or([cal.value.alpha_backlash_deg, cal.value.beta_backlash_deg])
}

/// Refits every robot of `store` (of `robots` robots) from its history and writes the
/// version. An empty history is an error that says how to fill it.
pub(crate) fn refine(
    store: &mut Store,
    robots: usize,
    cfg: &HistoryConfig,
    opts: &RefineOptions<'_>,
) -> Result<Refinement> {
    if store.move_count()? == 0 {
        bail!(
            "the move history of {} is empty: nothing to refit from (run `tessera reconfigure \
             --db {}` first; each reconfiguration logs its moves)",
            store.path().display(),
            store.path().display()
        );
    }
    let wall = std::time::Instant::now();
    let versions: BTreeMap<VersionId, (Timestamp, bool)> = store
        .versions()?
        .into_iter()
        .map(|v| (v.id, (v.created, v.provenance.starts_with(HISTORY))))
        .collect();
    let records = store.robots()?;
    let mut out = Refinement::default();
    for r in 0..robots {
        let takes = records
            .iter()
            .find(|x| x.index == r)
            .is_some_and(|x| x.state.takes_targets());
        let base = if takes {
            base_of(store, r, &versions)?
        } else {
            None
        };
        let Some((base, since)) = base else {
            out.skipped += 1;
            continue;
        };
        let moves = store.moves_after(r, since, cfg.max_moves.saturating_mul(4))?;
        if !new_moves(store, r, &versions, &moves)? {
            out.too_few.push((r, HistoryError::NoMoves));
            continue;
        }
        let comp = compensation_now(&moves, &base);
        let rows: Vec<(i64, tessera_store::MoveRecord)> =
            moves.iter().map(|m| (m.batch, m.record)).collect();
        match refit_from_history(&base, comp, &rows, cfg) {
            Ok(f) => out.fitted.push((r, f)),
            Err(e @ (HistoryError::NoMoves | HistoryError::TooFewMoves { .. })) => {
                out.too_few.push((r, e));
            }
            Err(e) => out.failed.push((r, e)),
        }
    }
    if !opts.dry_run {
        write(store, &mut out, opts)?;
    }
    out.wall_s = wall.elapsed().as_secs_f64();
    Ok(out)
}

fn write(store: &mut Store, out: &mut Refinement, opts: &RefineOptions<'_>) -> Result<()> {
    let now = Timestamp::now();
    if !out.fitted.is_empty() {
        let moves: usize = out.fitted.iter().map(|(_, f)| f.moves).sum();
        let rows: Vec<(usize, Calibration)> = out
            .fitted
            .iter()
            .map(|(r, f)| (*r, f.calibration))
            .collect();
        out.version = Some(store.add_calibration_version(
            &NewVersion {
                created: now,
                provenance: format!(
                    "{HISTORY}: {} robots refitted from {moves} logged moves; {} with too few \
                     moves, {} failed",
                    rows.len(),
                    out.too_few.len(),
                    out.failed.len()
                ),
                tag: opts.tag.map(str::to_string),
                note: opts.note.to_string(),
            },
            &rows,
            !opts.no_current,
        )?);
    }
    for (r, e) in &out.failed {
        store.flag_for_campaign(&[*r], &format!("refit from history failed: {e}"), now)?;
    }
    Ok(())
}

/// Prints what a refinement did.
pub(crate) fn print(out: &Refinement, opts: &RefineOptions<'_>) {
    let mut moved: Vec<f64> = out.fitted.iter().map(|(_, f)| f.moves as f64).collect();
    moved.sort_by(f64::total_cmp);
    let median = moved.get(moved.len() / 2).copied().unwrap_or(0.0);
    let mut rms: Vec<f64> = out.fitted.iter().map(|(_, f)| f.fit.rms_um).collect();
    rms.sort_by(f64::total_cmp);
    let fits = if out.fitted.is_empty() {
        String::new()
    } else {
        format!(
            " (median {median:.0} moves, fit residual median {:.2} um)",
            rms[rms.len() / 2]
        )
    };
    let none_new = out
        .too_few
        .iter()
        .filter(|(_, e)| matches!(e, HistoryError::NoMoves))
        .count();
    println!(
        "refinement from history: {} robots refitted{fits}; kept: {none_new} with no new moves \
         and {} with too few since their calibration; {} failed, {} skipped ({:.2} s wall)",
        out.fitted.len(),
        out.too_few.len() - none_new,
        out.failed.len(),
        out.skipped,
        out.wall_s
    );
    for (r, e) in out.failed.iter().take(20) {
        println!("  robot {r}: {e} (flagged for a campaign)");
    }
    match (out.version, opts.dry_run) {
        (_, true) => println!("--dry-run: nothing written"),
        (Some(v), false) => println!(
            "wrote calibration {v}{} (provenance history){}",
            opts.tag.map_or(String::new(), |t| format!(" `{t}`")),
            if opts.no_current {
                ", not made current (--no-current)"
            } else {
                ", now the refitted robots' current calibration"
            }
        ),
        (None, false) => println!("no robot refitted: no version written"),
    }
}
