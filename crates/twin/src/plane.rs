//! A focal plane: the segments of a [`tessera_geometry::Layout`] (module, segment, MUST, WST),
//! advanced together in virtual time, with the neighbour collisions between beta arms across
//! boards, modules and segments.
//!
//! # Neighbour contact
//!
//! The beta arms are the geometry crate's capsules at the robots' true joint angles. A pair
//! whose capsules overlap by `p` pushes them apart with `k p` (ASSUMPTION: `k` = 2e4 N/m, a
//! 1 mm wide arm bending at ~2 mm); the torque on each joint is `k p dc/dtheta` (the clearance
//! gradient, by central differences), linearised for the axis model's joint solver. The
//! motors feel it through their gears, so the firmware's current-based detection sees it.
//!
//! Checking every pair every tick is the cost to avoid, exactly: each robot accumulates an upper
//! bound of how far any point of its beta arm has moved (`(l_a + l_b) |d alpha| + l_b |d beta|`);
//! a pair last seen `c` mm apart cannot touch before the two bounds add up to `c`, so it is not
//! re-checked until then. No contact is ever missed by more than the tick it happens in.

use rayon::prelude::*;
use tessera_geometry::{JointAngles, Layout};

use crate::axis::JointLoad;
use crate::board::{Board, BoardConfig, POSITIONERS};
use crate::error::TwinError;
use crate::segment::{Segment, TICK_NS};

/// Where a robot of the layout lives in the twin.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Slot {
    /// Segment.
    pub segment: usize,
    /// Board within the segment.
    pub board: usize,
    /// Positioner on the board.
    pub positioner: usize,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct PairWatch {
    a: usize,
    b: usize,
    /// Travel sums of both robots when last checked, plus the clearance then.
    budget_mm: f64,
    in_contact: bool,
}

/// Contact parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactParams {
    /// Contact stiffness, N/m.
    pub stiffness_n_per_m: f64,
    /// Finite-difference step for the clearance gradient, degrees.
    pub gradient_step_deg: f64,
}

impl Default for ContactParams {
    fn default() -> Self {
        Self {
            stiffness_n_per_m: 2e4,
            gradient_step_deg: 0.01,
        }
    }
}

/// Below this many robots [`ParallelSplit::Auto`] runs serially: a module's tick is ~40 us of
/// work, about what rayon's fork-join and thread wake-ups cost per tick on the shared 2-core
/// sandbox (module: 1.3-1.6e6 positioner-ticks per wall-second serial against 0.6-1.4e6 split
/// over boards; BENCHMARKS.md).
pub const SERIAL_BELOW_ROBOTS: usize = 256;

/// How [`FocalPlane::advance`] spreads a tick over rayon's threads. Every choice computes each
/// board exactly the same way, so the results are bit-for-bit the same.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ParallelSplit {
    /// Serial below [`SERIAL_BELOW_ROBOTS`] robots or on one thread, else [`Self::Boards`].
    #[default]
    Auto,
    /// Every board of the plane is a work item of one parallel pass per tick (after the
    /// segments' bus slices): fine enough that a thread the OS preempts on the shared machine
    /// leaves little behind it (MUST: 936 items of ~30 us).
    Boards,
    /// Segments as the work items, each ticking its boards in order (coarse: 26 items at MUST).
    Segments,
    /// Everything on the calling thread.
    Serial,
}

/// Counters of the contact model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ContactStats {
    /// Pair clearance evaluations.
    pub checks: u64,
    /// Pair-ticks skipped by the travel bound.
    pub skipped: u64,
    /// Pair-ticks in contact.
    pub contact_ticks: u64,
}

/// A focal plane in virtual time.
#[derive(Debug, Clone)]
pub struct FocalPlane {
    /// The layout (robot index = layout index).
    pub layout: Layout,
    /// Segments.
    pub segments: Vec<Segment>,
    /// Contact model.
    pub contact: ContactParams,
    /// Contact counters.
    pub contact_stats: ContactStats,
    /// Parallel granularity.
    pub split: ParallelSplit,
    slots: Vec<Slot>,
    pairs: Vec<PairWatch>,
    travel_mm: Vec<f64>,
    last_joints: Vec<[f64; 2]>,
    joints: Vec<[f64; 2]>,
    loaded: Vec<usize>,
    now_ns: u64,
}

impl FocalPlane {
    /// Builds every board of `layout` (which must have bus addresses) with `config`; the
    /// robots start with alpha drawn from `seed` and beta folded at 170 deg (no contacts).
    pub fn new(layout: Layout, config: &BoardConfig, seed: u64) -> Result<Self, TwinError> {
        let mut slots = Vec::with_capacity(layout.robots.len());
        let mut seg_boards: Vec<Vec<(u8, u8)>> = Vec::new();
        for r in &layout.robots {
            let n = r.node.ok_or_else(|| {
                TwinError::Geometry(format!(
                    "robot {} has no bus address: use a modular layout",
                    r.index
                ))
            })?;
            let seg = usize::from(n.segment);
            if seg_boards.len() <= seg {
                seg_boards.resize(seg + 1, Vec::new());
            }
            let key = (n.module_in_segment, n.board);
            let boards = &mut seg_boards[seg];
            let bi = match boards.iter().position(|k| *k == key) {
                Some(i) => i,
                None => {
                    boards.push(key);
                    boards.len() - 1
                }
            };
            slots.push(Slot {
                segment: seg,
                board: bi,
                positioner: usize::from(n.positioner),
            });
        }
        let mut segments = Vec::with_capacity(seg_boards.len());
        for (si, keys) in seg_boards.iter().enumerate() {
            let mut boards = Vec::with_capacity(keys.len());
            for (bi, (module, board)) in keys.iter().enumerate() {
                let board_seed = seed ^ ((si as u64) << 32) ^ ((bi as u64) << 8) ^ 0x5EED;
                let joints: Vec<[f64; 2]> = (0..POSITIONERS)
                    .map(|p| {
                        let h = splitmix(board_seed.wrapping_add(p as u64));
                        [
                            10.0 + 340.0 * ((h >> 11) as f64 / (1u64 << 53) as f64),
                            170.0,
                        ]
                    })
                    .collect();
                boards.push(Board::new(
                    config.clone(),
                    *module,
                    *board,
                    &joints,
                    board_seed,
                )?);
            }
            segments.push(Segment::new(si, boards, seed.wrapping_add(si as u64)));
        }
        let pairs = layout
            .neighbours()
            .pairs()
            .map(|(a, b)| PairWatch {
                a,
                b,
                budget_mm: 0.0,
                in_contact: false,
            })
            .collect();
        let n = layout.robots.len();
        let mut plane = Self {
            layout,
            segments,
            contact: ContactParams::default(),
            contact_stats: ContactStats::default(),
            split: ParallelSplit::Auto,
            slots,
            pairs,
            travel_mm: vec![0.0; n],
            last_joints: vec![[0.0; 2]; n],
            joints: Vec::with_capacity(n),
            loaded: Vec::new(),
            now_ns: 0,
        };
        plane.last_joints = plane.oracle().joints_deg();
        Ok(plane)
    }

    /// Robots in the plane.
    pub fn robot_count(&self) -> usize {
        self.slots.len()
    }

    /// Virtual time, ns.
    pub fn now_ns(&self) -> u64 {
        self.now_ns
    }

    /// Where robot `index` lives.
    pub fn slot(&self, index: usize) -> Result<Slot, TwinError> {
        self.slots
            .get(index)
            .copied()
            .ok_or(TwinError::NoSuchPositioner {
                index,
                count: self.slots.len(),
            })
    }

    /// Segment `i`.
    pub fn segment_mut(&mut self, i: usize) -> Result<&mut Segment, TwinError> {
        let count = self.segments.len();
        self.segments
            .get_mut(i)
            .ok_or(TwinError::NoSuchSegment { index: i, count })
    }

    /// The board holding robot `index`, and its positioner number.
    pub fn board_of(&mut self, index: usize) -> Result<(&mut Board, usize), TwinError> {
        let s = self.slot(index)?;
        let seg = self.segment_mut(s.segment)?;
        let count = seg.boards.len();
        let b = seg
            .boards
            .get_mut(s.board)
            .ok_or(TwinError::NoSuchPositioner {
                index: s.board,
                count,
            })?;
        Ok((b, s.positioner))
    }

    /// Powers every board (the bootloaders start; see [`Self::boot`]).
    pub fn power_on(&mut self) {
        self.segments.par_iter_mut().for_each(Segment::power_on);
    }

    /// Powers every board and runs until every MCU has left its bootloader's boot window and
    /// runs the application (at most 1 s of virtual time).
    pub fn boot(&mut self) -> Result<(), TwinError> {
        self.power_on();
        for _ in 0..200 {
            let all = self
                .segments
                .iter()
                .flat_map(|s| &s.boards)
                .flat_map(|b| &b.mcus)
                .all(crate::mcu::Mcu::in_application);
            if all {
                self.advance(TICK_NS * 4);
                return Ok(());
            }
            self.advance(TICK_NS * 10);
        }
        Err(TwinError::Timeout {
            what: "application start",
            limit_s: 1.0,
        })
    }

    /// The board-test record: which MCU UID sits at which bus address, per segment (paper,
    /// "Manufacturing and testing at scale": every board is tested before integration, and the
    /// test station reads each MCU's UID at its positioner index; the module and board numbers
    /// come from where the board is mounted). It is a manufacturing record the host's discovery
    /// may use as its commissioning map, not ground truth of the physics.
    pub fn board_test_record(&self) -> Vec<Vec<([u8; 12], tessera_protocol::NodeId)>> {
        self.segments
            .iter()
            .map(|s| {
                s.boards
                    .iter()
                    .flat_map(|b| {
                        b.mcus.iter().enumerate().filter_map(|(i, m)| {
                            tessera_protocol::NodeId::new(b.module, b.board, i as u8)
                                .ok()
                                .map(|n| (m.hw.uid, n))
                        })
                    })
                    .collect()
            })
            .collect()
    }

    /// A Fiber View Camera image of the true fibre positions and the fiducials, through the
    /// camera model of `tessera-metrology` (same seed, same image).
    pub fn render_fvc_image(
        &self,
        camera: &tessera_metrology::Camera,
        seed: u64,
    ) -> Result<tessera_metrology::Image, TwinError> {
        let fibres = self.oracle().fibre_xy_mm();
        let fiducials: Vec<[f64; 2]> = self
            .layout
            .fiducials
            .iter()
            .map(|f| [f.keepout.centre.x_mm, f.keepout.centre.y_mm])
            .collect();
        camera
            .render(&fibres, &fiducials, seed)
            .map_err(|e| TwinError::Metrology(e.to_string()))
    }

    /// Advances every segment by `duration_ns`: per tick one pass in which every segment runs
    /// its bus slice and then ticks its boards (segments share nothing), then the neighbour
    /// contacts.
    ///
    /// Parallel granularity ([`Self::split`], [`ParallelSplit::Auto`] by default): a small
    /// plane runs serially (its tick is shorter than a fork-join on the shared machine); a
    /// larger one ticks all its boards as the work items of one parallel pass per tick. Each
    /// board's computation is the same whatever the split, so the result does not depend on it
    /// (test `tests/speed.rs`).
    pub fn advance(&mut self, duration_ns: u64) {
        let end = self.now_ns + duration_ns;
        let threads = rayon::current_num_threads();
        let split = match self.split {
            ParallelSplit::Auto if threads < 2 || self.slots.len() < SERIAL_BELOW_ROBOTS => {
                ParallelSplit::Serial
            }
            ParallelSplit::Auto => ParallelSplit::Boards,
            s => s,
        };
        for s in &mut self.segments {
            s.begin_window();
        }
        while self.now_ns < end {
            let next_tick = (self.now_ns / TICK_NS + 1) * TICK_NS;
            let until = next_tick.min(end);
            let ticks = until == next_tick;
            match split {
                ParallelSplit::Segments => self.segments.par_iter_mut().for_each(|s| {
                    s.run_bus(until);
                    if ticks {
                        let alone = std::mem::replace(&mut s.parallel, false);
                        s.tick(next_tick);
                        s.parallel = alone;
                    }
                }),
                ParallelSplit::Boards => {
                    // The bus slices are short when the buses are quiet (the boards' pending
                    // frame notes): serially, then every board of the plane in one pass.
                    for s in &mut self.segments {
                        s.run_bus(until);
                    }
                    if ticks {
                        let t_us = next_tick / 1000;
                        let mut boards: Vec<&mut Board> = self
                            .segments
                            .iter_mut()
                            .flat_map(|s| s.boards.iter_mut())
                            .collect();
                        boards.par_iter_mut().for_each(|b| b.tick(t_us));
                        drop(boards);
                        for s in &mut self.segments {
                            s.mark_ticked(next_tick);
                        }
                    }
                }
                _ => self.segments.iter_mut().for_each(|s| {
                    s.run_bus(until);
                    if ticks {
                        let alone = std::mem::replace(&mut s.parallel, false);
                        s.tick(next_tick);
                        s.parallel = alone;
                    }
                }),
            }
            if ticks {
                self.update_contacts();
            }
            self.now_ns = until;
        }
        for s in &mut self.segments {
            s.end_window();
        }
    }

    /// Gathers the true joints the last tick left (layout order) into `self.joints`.
    fn gather_ticked_joints(&mut self) {
        self.joints.clear();
        for s in &self.slots {
            let j = self
                .segments
                .get(s.segment)
                .and_then(|g| g.boards.get(s.board))
                .and_then(|b| b.ticked_joints_deg().get(s.positioner))
                .copied()
                .unwrap_or([0.0; 2]);
            self.joints.push(j);
        }
    }

    fn update_contacts(&mut self) {
        self.gather_ticked_joints();
        let joints = std::mem::take(&mut self.joints);
        let inst = &self.layout.instrument;
        let reach_a = inst.alpha_arm_mm + inst.beta_arm_mm + inst.beta_arm.end_beyond_fibre_mm;
        let reach_b = inst.beta_arm_mm + inst.beta_arm.end_beyond_fibre_mm;
        for (i, (j, last)) in joints.iter().zip(self.last_joints.iter()).enumerate() {
            let d = reach_a * (j[0] - last[0]).to_radians().abs()
                + reach_b * (j[1] - last[1]).to_radians().abs();
            if let Some(t) = self.travel_mm.get_mut(i) {
                *t += d;
            }
        }
        self.last_joints.clone_from(&joints);
        let mut loads: Vec<(usize, usize, JointLoad)> = Vec::new();
        let k = self.contact.stiffness_n_per_m;
        let h = self.contact.gradient_step_deg;
        let layout = &self.layout;
        let travel = &self.travel_mm;
        let clearance = |i: usize, ji: [f64; 2], jb: usize, jj: [f64; 2]| -> f64 {
            match (
                layout.beta_capsule(i, JointAngles::new(ji[0], ji[1])),
                layout.beta_capsule(jb, JointAngles::new(jj[0], jj[1])),
            ) {
                (Ok(a), Ok(b)) => a.clearance_to(&b),
                _ => f64::INFINITY,
            }
        };
        for p in &mut self.pairs {
            let moved = travel[p.a] + travel[p.b];
            if !p.in_contact && moved < p.budget_mm {
                self.contact_stats.skipped += 1;
                continue;
            }
            self.contact_stats.checks += 1;
            let (ja, jb) = (joints[p.a], joints[p.b]);
            let c = clearance(p.a, ja, p.b, jb);
            p.in_contact = c < 0.0;
            p.budget_mm = moved + c.max(0.0);
            if !p.in_contact {
                continue;
            }
            self.contact_stats.contact_ticks += 1;
            let pen_m = -c * 1e-3;
            for (me, other, jm, jo, first) in [(p.a, p.b, ja, jb, true), (p.b, p.a, jb, ja, false)]
            {
                for axis in 0..2 {
                    let mut plus = jm;
                    let mut minus = jm;
                    plus[axis] += h;
                    minus[axis] -= h;
                    let (cp, cm) = if first {
                        (
                            clearance(me, plus, other, jo),
                            clearance(me, minus, other, jo),
                        )
                    } else {
                        (
                            clearance(other, jo, me, plus),
                            clearance(other, jo, me, minus),
                        )
                    };
                    // d clearance / d theta, m per rad.
                    let g = (cp - cm) * 1e-3 / (2.0 * h.to_radians());
                    let load = JointLoad {
                        torque_nm: k * pen_m * g,
                        stiffness_nm_per_rad: k * g * g,
                        at_rad: jm[axis].to_radians(),
                    };
                    loads.push((me, axis, load));
                }
            }
        }
        self.joints = joints;
        self.apply_loads(&loads);
    }

    fn mcu_mut(&mut self, robot: usize) -> Option<&mut crate::mcu::Mcu> {
        let s = self.slots.get(robot).copied()?;
        self.segments
            .get_mut(s.segment)
            .and_then(|g| g.boards.get_mut(s.board))
            .and_then(|b| b.mcus.get_mut(s.positioner))
    }

    fn apply_loads(&mut self, loads: &[(usize, usize, JointLoad)]) {
        // Clear last tick's loads on the robots that had them (the plane owns every robot's
        // `loads`; all others are still at their default), then sum the new ones.
        let loaded = std::mem::take(&mut self.loaded);
        for &r in &loaded {
            if let Some(m) = self.mcu_mut(r) {
                m.loads = [JointLoad::default(); 2];
            }
        }
        self.loaded = loaded;
        self.loaded.clear();
        self.loaded.extend(loads.iter().map(|l| l.0));
        for (robot, axis, l) in loads {
            let Some(s) = self.slots.get(*robot).copied() else {
                continue;
            };
            let Some(m) = self
                .segments
                .get_mut(s.segment)
                .and_then(|g| g.boards.get_mut(s.board))
                .and_then(|b| b.mcus.get_mut(s.positioner))
            else {
                continue;
            };
            if let Some(cur) = m.loads.get_mut(*axis) {
                // Two linearised loads at the same angle add.
                cur.torque_nm += l.torque_nm;
                cur.stiffness_nm_per_rad += l.stiffness_nm_per_rad;
                cur.at_rad = l.at_rad;
            }
        }
    }
}

fn splitmix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}
