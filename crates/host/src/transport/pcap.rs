//! pcap capture files of CAN frames (link type `LINKTYPE_CAN_SOCKETCAN`, 227), the form
//! Wireshark, tshark and tcpdump read, written from `candump -L` records.
//!
//! Each packet is the SocketCAN frame with the identifier in network byte order: 4 bytes of
//! identifier and flags (`CAN_EFF_FLAG` 0x80000000, `CAN_RTR_FLAG` 0x40000000,
//! `CAN_ERR_FLAG` 0x20000000), the payload length, the FD flags byte, two reserved bytes (the
//! second the raw DLC of a classic frame above 8), then the payload padded to 8 bytes (64 for
//! CAN FD). Source: the tcpdump.org LINKTYPE_CAN_SOCKETCAN page and `<linux/can.h>`.

use std::io::{self, Write};

use super::candump::{Body, CAN_ERR_FLAG, Record};

/// The pcap link type of SocketCAN frames.
pub const LINKTYPE_CAN_SOCKETCAN: u32 = 227;

const CAN_EFF_FLAG: u32 = 0x8000_0000;
const CAN_RTR_FLAG: u32 = 0x4000_0000;
/// `CANFD_FDF`: marks a CAN FD frame in the flags byte.
const CANFD_FDF: u8 = 0x04;

/// Writes a pcap file (microsecond timestamps, little-endian headers) one record at a time.
pub struct PcapWriter<W: Write> {
    out: W,
    /// Packets written.
    pub packets: u64,
}

impl<W: Write> PcapWriter<W> {
    /// Writes the file header.
    pub fn new(mut out: W) -> io::Result<Self> {
        let mut h = Vec::with_capacity(24);
        h.extend_from_slice(&0xA1B2_C3D4u32.to_le_bytes()); // magic: microseconds
        h.extend_from_slice(&2u16.to_le_bytes());
        h.extend_from_slice(&4u16.to_le_bytes());
        h.extend_from_slice(&0i32.to_le_bytes()); // time zone: UTC
        h.extend_from_slice(&0u32.to_le_bytes()); // accuracy
        h.extend_from_slice(&65_535u32.to_le_bytes()); // snapshot length
        h.extend_from_slice(&LINKTYPE_CAN_SOCKETCAN.to_le_bytes());
        out.write_all(&h)?;
        Ok(Self { out, packets: 0 })
    }

    /// Writes one frame with its timestamp.
    pub fn write(&mut self, r: &Record) -> io::Result<()> {
        let packet = socketcan_packet(&r.body);
        let len = u32::try_from(packet.len()).unwrap_or(u32::MAX);
        let secs = u32::try_from(r.time_us / 1_000_000).unwrap_or(u32::MAX);
        let micros = (r.time_us % 1_000_000) as u32;
        let mut h = [0u8; 16];
        for (d, v) in h.chunks_exact_mut(4).zip([secs, micros, len, len]) {
            d.copy_from_slice(&v.to_le_bytes());
        }
        self.out.write_all(&h)?;
        self.out.write_all(&packet)?;
        self.packets += 1;
        Ok(())
    }

    /// Flushes and returns the writer.
    pub fn finish(mut self) -> io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}

/// The SocketCAN frame of a record.
pub fn socketcan_packet(body: &Body) -> Vec<u8> {
    let eff = |extended: bool| if extended { CAN_EFF_FLAG } else { 0 };
    let (id, len, flags, len8, data, pad_to): (u32, usize, u8, u8, &[u8], usize) = match body {
        Body::Data {
            id,
            extended,
            data,
            len8_dlc,
        } => (
            id | eff(*extended),
            data.len(),
            0,
            len8_dlc.unwrap_or(0),
            data,
            8,
        ),
        Body::Remote { id, extended, dlc } => (
            id | eff(*extended) | CAN_RTR_FLAG,
            usize::from((*dlc).min(8)),
            0,
            0,
            &[],
            8,
        ),
        Body::Fd {
            id,
            extended,
            flags,
            data,
        } => (
            id | eff(*extended),
            data.len(),
            CANFD_FDF | flags,
            0,
            data,
            64,
        ),
        Body::Error { class, data } => (class | CAN_ERR_FLAG, data.len(), 0, 0, data, 8),
    };
    let mut p = Vec::with_capacity(8 + pad_to);
    p.extend_from_slice(&id.to_be_bytes());
    p.push(u8::try_from(len).unwrap_or(u8::MAX));
    p.extend_from_slice(&[flags, 0, len8]);
    p.extend_from_slice(data);
    p.resize(8 + pad_to, 0);
    p
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transport::candump::parse;

    #[test]
    fn packets_follow_the_link_type() {
        let r = parse(b"(1700000000.000250) can0 0C8A4C10#0102").unwrap();
        assert_eq!(
            socketcan_packet(&r.body),
            [0x8C, 0x8A, 0x4C, 0x10, 2, 0, 0, 0, 1, 2, 0, 0, 0, 0, 0, 0]
        );
        let e = parse(b"(1.0) can0 20000040#0000000000000000").unwrap();
        assert_eq!(socketcan_packet(&e.body)[..5], [0x20, 0, 0, 0x40, 8]);
        let fd = parse(b"(1.0) can0 123##1AABB").unwrap();
        let p = socketcan_packet(&fd.body);
        assert_eq!((p.len(), p[4], p[5]), (72, 2, CANFD_FDF | 1));
        let mut w = PcapWriter::new(Vec::new()).unwrap();
        w.write(&r).unwrap();
        let file = w.finish().unwrap();
        assert_eq!(file.len(), 24 + 16 + 16);
        assert_eq!(file[20..24], 227u32.to_le_bytes());
        assert_eq!(file[24..28], 1_700_000_000u32.to_le_bytes());
        assert_eq!(file[28..32], 250u32.to_le_bytes());
    }
}
