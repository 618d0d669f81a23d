//! Hierarchical node address of a robot on the focal plane.
//!
//! The paper addresses each MCU by module number, board index (0-2) and positioner index
//! (0-20), with at most 12 modules on one 1 Mbit/s CAN segment ("Scalability"). On a focal
//! plane of hundreds of modules the module number is therefore relative to its segment, and
//! the segment picks the host interface. [`NodeAddress`] carries those four plain numbers; the
//! wire encoding of the in-segment part is the protocol crate's `NodeId`
//! (`NodeId::new(module_in_segment, board, positioner)`), and the hierarchy's sizes are the
//! protocol's.

use serde::{Deserialize, Serialize};

/// Modules per CAN segment (paper: 12 modules = 36 boards = 756 positioners).
pub const MODULES_PER_SEGMENT: usize = tessera_protocol::id::MODULES_PER_SEGMENT as usize;

/// Where a robot sits in the bus hierarchy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct NodeAddress {
    /// CAN segment (one host interface each), 0-based.
    pub segment: u16,
    /// Module on that segment, 0-11 (daisy-chain order).
    pub module_in_segment: u8,
    /// Board in the module, 0-2.
    pub board: u8,
    /// Positioner on the board, 0-20.
    pub positioner: u8,
}

impl NodeAddress {
    /// Global module index: `segment * 12 + module_in_segment` (modules are numbered along the
    /// segments).
    pub fn module_index(&self) -> usize {
        self.segment as usize * MODULES_PER_SEGMENT + self.module_in_segment as usize
    }

    /// Index of this robot inside its segment, `module_in_segment * 63 + board * 21 + positioner`
    /// (0-755), the same numbering as the protocol's `NodeId::index`.
    pub fn index_in_segment(&self) -> u16 {
        self.module_in_segment as u16 * 63 + self.board as u16 * 21 + self.positioner as u16
    }
}

impl core::fmt::Display for NodeAddress {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "s{}.m{}.b{}.p{}",
            self.segment, self.module_in_segment, self.board, self.positioner
        )
    }
}
