//! Options, progress, errors and the report of an update.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use tessera_protocol::image::ImageError;
use tessera_protocol::{FirmwareVersion, NodeId};

/// Options of an update.
#[derive(Debug, Clone)]
pub struct UpdateOptions {
    /// Repair rounds after the first stream.
    pub max_rounds: usize,
    /// Chunks queued per pacing step.
    pub batch: usize,
    /// Boot the new application after verification.
    pub boot: bool,
    /// Update nodes that already run this version too.
    pub force: bool,
    /// Set to stop the update between batches (Ctrl-C); a later run resumes.
    pub abort: Option<Arc<AtomicBool>>,
    /// Most time to wait for the flash erase, s.
    pub erase_timeout_s: f64,
}

impl Default for UpdateOptions {
    fn default() -> Self {
        Self {
            max_rounds: 8,
            batch: 128,
            boot: true,
            force: false,
            abort: None,
            erase_timeout_s: 5.0,
        }
    }
}

/// Receives progress of every segment (called from the segment threads).
pub trait UpdateProgress: Sync {
    /// A segment entered a stage.
    fn stage(&self, segment: u16, stage: &str);
    /// Chunks sent so far out of the chunks of this round.
    fn chunks(&self, segment: u16, sent: u64, total: u64);
}

/// Progress that goes nowhere.
pub struct NoProgress;

impl UpdateProgress for NoProgress {
    fn stage(&self, _: u16, _: &str) {}
    fn chunks(&self, _: u16, _: u64, _: u64) {}
}

/// Why an update could not start or finish.
#[derive(Debug, thiserror::Error)]
pub enum UpdateError {
    /// The image itself is unusable (or no node's slot could take it): nothing was sent.
    #[error("firmware image refused, no node was touched: {0}")]
    Image(ImageError),
    /// Interrupted; run the same command again to resume.
    #[error(
        "update interrupted after {chunks_sent} chunks; run the same update again to resume (the nodes keep what they received)"
    )]
    Interrupted {
        /// Chunks sent before the interruption, all segments.
        chunks_sent: u64,
        /// The partial report.
        report: Box<UpdateReport>,
    },
}

impl From<ImageError> for UpdateError {
    fn from(e: ImageError) -> Self {
        Self::Image(e)
    }
}

/// What happened on one segment.
#[derive(Debug, Clone, Default)]
pub struct SegmentUpdate {
    /// Segment.
    pub segment: u16,
    /// Nodes of the layout on it.
    pub nodes: usize,
    /// Nodes verified running the new image.
    pub verified: Vec<NodeId>,
    /// Nodes that already ran it.
    pub up_to_date: Vec<NodeId>,
    /// Nodes that failed, with the reason and where each ended (back on its previous
    /// application, or in its bootloader and why).
    pub failed: Vec<(NodeId, String)>,
    /// Of the failed nodes, those taken out of their application that are not known to run
    /// one now (no bootable image, no answer, or an interrupted update waiting to resume).
    pub stranded: Vec<NodeId>,
    /// Chunk frames sent (first stream and repairs).
    pub chunks_sent: u64,
    /// Repair rounds used.
    pub rounds: usize,
    /// Segment clock from start to end, s.
    pub elapsed_s: f64,
    /// Of which streaming and repairing chunks, s.
    pub stream_s: f64,
    /// Interrupted by the abort flag.
    pub interrupted: bool,
}

/// The whole update.
#[derive(Debug, Clone, Default)]
pub struct UpdateReport {
    /// Image length, bytes.
    pub image_len: usize,
    /// Chunks of the image.
    pub chunks: usize,
    /// Version in the image.
    pub version: Option<FirmwareVersion>,
    /// Session number used.
    pub session: u8,
    /// Per segment.
    pub segments: Vec<SegmentUpdate>,
    /// The raw limit for one segment: every chunk frame once, back to back, exact stuffing, s.
    pub raw_limit_s: f64,
}

impl UpdateReport {
    /// Nodes failed on all segments.
    pub fn failed(&self) -> usize {
        self.segments.iter().map(|s| s.failed.len()).sum()
    }
    /// Nodes on all segments taken out of their application and not known to run one now.
    pub fn stranded(&self) -> usize {
        self.segments.iter().map(|s| s.stranded.len()).sum()
    }
    /// Nodes verified on all segments (updated or already up to date).
    pub fn verified(&self) -> usize {
        self.segments
            .iter()
            .map(|s| s.verified.len() + s.up_to_date.len())
            .sum()
    }
    /// Longest segment, s (segments run in parallel).
    pub fn elapsed_s(&self) -> f64 {
        self.segments
            .iter()
            .map(|s| s.elapsed_s)
            .fold(0.0, f64::max)
    }
}
