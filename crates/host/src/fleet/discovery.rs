//! First-boot discovery: find every unassigned node by its 96-bit MCU UID with the protocol's
//! LSS-fastscan-style binary search (`Request::UidSearch`), and give it its node id
//! (`Request::UidAssign`).
//!
//! For each node: reset the search (every unassigned node answers), then for each of the
//! three UID words find the word bit by bit from the top (a probe with the next bit 0 is
//! answered by some node, or the bit is 1), confirm it (`bits = 32`: only matching nodes go on
//! to the next word), and after word 2 exactly one node is selected; it takes the id given.
//! Which id: from the commissioning map (UID -> bus address, written when boards are tested,
//! paper "Manufacturing and testing at scale"), or else the next free id in ascending order.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::time::Duration;

use tessera_protocol::{Address, NodeId, Request};

use crate::engine::{CommandError, SegmentEngine};
use crate::transport::Transport;

/// One discovered node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Discovered {
    /// Its UID.
    pub uid: [u8; 12],
    /// The id it took.
    pub node: NodeId,
    /// The id came from the commissioning map (false: next free id).
    pub from_map: bool,
}

/// Result of discovery on one segment.
#[derive(Debug, Clone, Default)]
pub struct DiscoveryReport {
    /// Nodes found and assigned, in discovery order.
    pub assigned: Vec<Discovered>,
    /// Probes sent.
    pub probes: u64,
    /// Segment clock spent, s.
    pub elapsed_s: f64,
    /// Problems met (a node that vanished mid-search, an assignment not confirmed).
    pub problems: Vec<String>,
}

fn uid_from_words(w: [u32; 3]) -> [u8; 12] {
    let mut uid = [0u8; 12];
    for (i, word) in w.iter().enumerate() {
        uid[i * 4..i * 4 + 4].copy_from_slice(&word.to_le_bytes());
    }
    uid
}

fn probe<T: Transport>(
    e: &mut SegmentEngine<T>,
    r: &mut DiscoveryReport,
    word: u8,
    bits: u8,
    value: u32,
) -> Result<bool, CommandError> {
    r.probes += 1;
    Ok(e.probe(
        Address::Unassigned,
        Request::UidSearch { word, bits, value },
    )?
    .is_some())
}

/// Finds one unassigned node's UID (leaving it selected), or `None` if none is left.
fn find_one<T: Transport>(
    e: &mut SegmentEngine<T>,
    r: &mut DiscoveryReport,
) -> Result<Option<[u8; 12]>, CommandError> {
    if !probe(e, r, 0, 0, 0)? {
        return Ok(None);
    }
    let mut words = [0u32; 3];
    for w in 0..3u8 {
        let mut prefix = 0u32;
        for b in 1..32u8 {
            let bit = 1u32 << (32 - u32::from(b));
            if !probe(e, r, w, b, prefix)? {
                prefix |= bit;
            }
        }
        // The last bit is found by the confirmation itself (a 32-bit probe confirms the word
        // in the nodes that answer it): LSB 0 first, else 1.
        let word = if probe(e, r, w, 32, prefix)? {
            prefix
        } else if probe(e, r, w, 32, prefix | 1)? {
            prefix | 1
        } else {
            r.problems.push(format!(
                "node vanished while confirming UID word {w} ({prefix:#010x})"
            ));
            return Ok(None);
        };
        words[usize::from(w)] = word;
    }
    Ok(Some(uid_from_words(words)))
}

/// Discovers and assigns every unassigned node of the segment. `map` gives the id of known
/// UIDs; `taken` are ids already in use on the segment (never given again).
pub fn discover_segment<T: Transport>(
    e: &mut SegmentEngine<T>,
    map: &HashMap<[u8; 12], NodeId>,
    taken: &BTreeSet<NodeId>,
    probe_timeout: Duration,
) -> Result<DiscoveryReport, CommandError> {
    let start = e.now();
    let saved = e.config.reply_timeout;
    e.config.reply_timeout = probe_timeout;
    let mut r = DiscoveryReport::default();
    let mut used: BTreeSet<NodeId> = taken.clone();
    let result = (|| {
        for _ in 0..tessera_protocol::id::POSITIONERS_PER_SEGMENT as usize + 8 {
            let Some(uid) = find_one(e, &mut r)? else {
                break;
            };
            let (node, from_map) = match map.get(&uid) {
                Some(n) if !used.contains(n) => (*n, true),
                _ => match NodeId::all().find(|n| !used.contains(n)) {
                    Some(n) => (n, false),
                    None => {
                        r.problems
                            .push(format!("no free node id left for UID {}", hex(&uid)));
                        break;
                    }
                },
            };
            e.config.reply_timeout = saved;
            let ack = e.probe(Address::Unassigned, Request::UidAssign { node })?;
            e.config.reply_timeout = probe_timeout;
            match ack {
                Some(a) if a.from == Address::Node(node) && a.code.is_ok() => {
                    used.insert(node);
                    r.assigned.push(Discovered {
                        uid,
                        node,
                        from_map,
                    });
                }
                other => {
                    r.problems.push(format!(
                        "UID {} did not confirm id {node}: {other:?}",
                        hex(&uid)
                    ));
                    break;
                }
            }
        }
        Ok::<(), CommandError>(())
    })();
    e.config.reply_timeout = saved;
    result?;
    r.elapsed_s = e.now().since(start).as_secs_f64();
    Ok(r)
}

/// Hex text of a UID.
pub fn hex(uid: &[u8; 12]) -> String {
    uid.iter().map(|b| format!("{b:02x}")).collect()
}

/// Parses the hex text of a UID.
pub fn parse_uid(s: &str) -> Option<[u8; 12]> {
    let s = s.trim();
    if s.len() != 24 {
        return None;
    }
    let mut uid = [0u8; 12];
    for (i, b) in uid.iter_mut().enumerate() {
        *b = u8::from_str_radix(s.get(2 * i..2 * i + 2)?, 16).ok()?;
    }
    Some(uid)
}

/// Reads a commissioning map: lines `UID_HEX,segment,module,board,positioner` (`#` comments).
/// Errors name the line.
pub fn read_uid_map(text: &str) -> Result<BTreeMap<u16, HashMap<[u8; 12], NodeId>>, String> {
    let mut out: BTreeMap<u16, HashMap<[u8; 12], NodeId>> = BTreeMap::new();
    for (i, line) in text.lines().enumerate() {
        let l = line.trim();
        if l.is_empty() || l.starts_with('#') || l.starts_with("uid") {
            continue;
        }
        let f: Vec<&str> = l.split(',').map(str::trim).collect();
        let bad = |what: &str| format!("line {}: {what}: `{l}`", i + 1);
        if f.len() != 5 {
            return Err(bad("expected uid,segment,module,board,positioner"));
        }
        let uid = parse_uid(f[0]).ok_or_else(|| bad("UID is not 24 hex digits"))?;
        let seg = f[1]
            .parse::<u16>()
            .map_err(|_| bad("segment is not a number 0-65535"))?;
        // A u8 parse: `300` is refused, not wrapped to 44.
        let part = |k: usize| f[k].parse::<u8>().map_err(|_| bad("not a number 0-255"));
        let node = NodeId::new(part(2)?, part(3)?, part(4)?).map_err(|e| bad(&e.to_string()))?;
        out.entry(seg).or_default().insert(uid, node);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uid_map_parses_and_names_bad_lines() {
        let m = read_uid_map("# x\n00112233445566778899aabb,0,1,2,3\n").unwrap();
        assert_eq!(m[&0].len(), 1);
        let e = read_uid_map("00112233445566778899aabb,0,1,2,3\nzz,0,0,0,0\n").unwrap_err();
        assert!(e.starts_with("line 2"), "{e}");
        let e = read_uid_map("00112233445566778899aabb,0,12,0,0\n").unwrap_err();
        assert!(e.contains("module 12"), "{e}");
        let uid = parse_uid("00112233445566778899aabb").unwrap();
        assert_eq!(hex(&uid), "00112233445566778899aabb");
    }
}
