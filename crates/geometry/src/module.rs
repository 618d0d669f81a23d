//! The 63-robot triangular module and its split into three boards of 21.
//!
//! A module is a triangular lattice of 11 sites per side (66 sites) with its 3 corners removed
//! (paper, "New Modular Approach": 3 x 21 = 63 positioners per triangular module). The corners
//! hold fiducials: they are the sites farthest from the module's centre, so fiducials
//! there are spread over the whole focal plane and every module carries three.
//!
//! Sites are named by barycentric lattice coordinates `(a, b, c)`, non-negative integers with
//! `a + b + c = 10`; corner A = (10, 0, 0), B = (0, 10, 0), C = (0, 0, 10).
//!
//! # Board split
//!
//! The paper's three boards are identical, so the split is the module's 120-degree rotational
//! symmetry: board 0 takes the sites nearer corner A than B and C (largest `a`), board 1 those
//! nearest B, board 2 those nearest C. Sites equidistant from two corners go to the earlier
//! corner in the cyclic order A -> B -> C -> A (`a == b` goes to A, `b == c` to B, `c == a` to
//! C). Each board then holds 22 sites, one of them its corner fiducial, i.e. 21 robots, and
//! board `k` is board 0 rotated by `k x 120` degrees about the module centroid: positioner `p`
//! of every board sits at the same place on the same PCB.
//!
//! Positioner numbering inside a board: by rows parallel to the opposite module edge, starting
//! at the row next to the board's corner (largest own coordinate first), and inside a row by
//! the next corner's coordinate, largest first. Positioner 0 is beside the corner fiducial.

use serde::{Deserialize, Serialize};

/// Sites per module side.
pub const SIDE_SITES: i32 = 11;
/// Robots per module (paper: 3 boards of 21).
pub const ROBOTS_PER_MODULE: usize = ROBOTS_PER_BOARD * BOARDS_PER_MODULE;
/// Robots per board (paper), the protocol's positioners per board.
pub const ROBOTS_PER_BOARD: usize = tessera_protocol::id::POSITIONERS_PER_BOARD as usize;
/// Boards per module (paper), the protocol's.
pub const BOARDS_PER_MODULE: usize = tessera_protocol::id::BOARDS_PER_MODULE as usize;

/// Barycentric coordinates of a module site, `a + b + c = SIDE_SITES - 1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct ModuleSite {
    /// Steps from edge BC toward corner A.
    pub a: i32,
    /// Steps from edge CA toward corner B.
    pub b: i32,
    /// Steps from edge AB toward corner C.
    pub c: i32,
}

impl ModuleSite {
    /// Rotate one corner forward: A -> B -> C -> A, i.e. `(a, b, c) -> (c, a, b)`.
    pub const fn rotate_forward(self) -> Self {
        Self {
            a: self.c,
            b: self.a,
            c: self.b,
        }
    }

    /// Inverse of [`Self::rotate_forward`].
    pub const fn rotate_back(self) -> Self {
        Self {
            a: self.b,
            b: self.c,
            c: self.a,
        }
    }

    /// Which corner (0 = A, 1 = B, 2 = C) this site is, if it is one.
    pub fn corner(self) -> Option<u8> {
        let n = SIDE_SITES - 1;
        match (self.a, self.b, self.c) {
            (a, _, _) if a == n => Some(0),
            (_, b, _) if b == n => Some(1),
            (_, _, c) if c == n => Some(2),
            _ => None,
        }
    }

    /// Board 0-2 that owns this site (see the module docs for the rule).
    pub fn board(self) -> u8 {
        let mut s = self;
        for k in 0..3u8 {
            if owned_by_first_corner(s) {
                return k;
            }
            s = s.rotate_back();
        }
        // Unreachable for valid sites: the three rules partition the triangle.
        0
    }
}

fn owned_by_first_corner(s: ModuleSite) -> bool {
    s.a >= s.b && s.a > s.c
}

/// One robot slot of the module: its lattice site, board and positioner index.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ModuleSlot {
    /// Lattice site.
    pub site: ModuleSite,
    /// Board 0-2.
    pub board: u8,
    /// Positioner 0-20 on that board.
    pub positioner: u8,
}

/// Board 0's 21 sites in positioner order.
fn board0_sites() -> Vec<ModuleSite> {
    let n = SIDE_SITES - 1;
    let mut v: Vec<ModuleSite> = (0..=n)
        .flat_map(|a| (0..=n - a).map(move |b| ModuleSite { a, b, c: n - a - b }))
        .filter(|s| s.corner().is_none() && s.board() == 0)
        .collect();
    v.sort_by(|x, y| y.a.cmp(&x.a).then(y.b.cmp(&x.b)));
    v
}

/// All 63 robot slots, ordered by board then positioner (index = `board * 21 + positioner`).
pub fn module_slots() -> Vec<ModuleSlot> {
    let b0 = board0_sites();
    let mut out = Vec::with_capacity(ROBOTS_PER_MODULE);
    for board in 0..BOARDS_PER_MODULE as u8 {
        for (p, s0) in b0.iter().enumerate() {
            let mut s = *s0;
            for _ in 0..board {
                s = s.rotate_forward();
            }
            out.push(ModuleSlot {
                site: s,
                board,
                positioner: p as u8,
            });
        }
    }
    out
}

/// The three corner (fiducial) sites A, B, C.
pub fn corner_sites() -> [ModuleSite; 3] {
    let n = SIDE_SITES - 1;
    [
        ModuleSite { a: n, b: 0, c: 0 },
        ModuleSite { a: 0, b: n, c: 0 },
        ModuleSite { a: 0, b: 0, c: n },
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;

    #[test]
    fn sixty_three_distinct_slots_in_three_boards() {
        let slots = module_slots();
        assert_eq!(slots.len(), 63);
        let sites: HashSet<_> = slots.iter().map(|s| s.site).collect();
        assert_eq!(sites.len(), 63);
        for b in 0..3u8 {
            let on: Vec<_> = slots.iter().filter(|s| s.board == b).collect();
            assert_eq!(on.len(), 21);
            let ps: HashSet<_> = on.iter().map(|s| s.positioner).collect();
            assert_eq!(ps.len(), 21);
            assert!(
                on.iter()
                    .all(|s| s.site.board() == b && s.site.corner().is_none())
            );
        }
        for c in corner_sites() {
            assert!(!sites.contains(&c));
        }
    }

    #[test]
    fn boards_are_rotations_of_each_other() {
        let slots = module_slots();
        for s in &slots[..21] {
            let s1 = slots[21 + s.positioner as usize];
            let s2 = slots[42 + s.positioner as usize];
            assert_eq!(s.site.rotate_forward(), s1.site);
            assert_eq!(s1.site.rotate_forward(), s2.site);
        }
        // Positioner 0 is next to the corner fiducial.
        assert_eq!(slots[0].site.a, SIDE_SITES - 2);
    }
}
