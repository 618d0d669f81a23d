//! Linux SocketCAN (`can0` on a real adapter such as a PEAK PCAN-USB or a CANable with the
//! gs_usb firmware, or `vcan0` for a virtual bus).
//!
//! Received frames carry the kernel's receive timestamp (`SO_TIMESTAMPNS`, taken when the
//! driver handed the frame to the network stack), not the moment this process read them, so a
//! busy host does not smear a burst of replies. Asked to report transmissions (a recording),
//! the socket also receives its own frames back (`CAN_RAW_RECV_OWN_MSGS`): the kernel echoes a
//! sent frame once the adapter has transmitted it, stamped then.
//!
//! Bring an interface up before opening it:
//!
//! ```text
//! ip link set can0 type can bitrate 1000000 sample-point 0.75 && ip link set up can0
//! # or, without hardware:
//! modprobe vcan && ip link add dev vcan0 type vcan && ip link set up vcan0
//! ```

use tessera_protocol::Frame;

use super::{TimedFrame, Transport, TransportError};
use crate::time::BusTime;

#[cfg(target_os = "linux")]
mod imp {
    use std::collections::VecDeque;
    use std::io;
    use std::time::SystemTime;

    use socketcan::{CanFrame, CanSocket, EmbeddedFrame, ExtendedId, Socket, SocketOptions};

    use super::*;
    use crate::transport::WallClock;

    /// Frames kept while waiting for their echo (a socket's default transmit queue is far
    /// shorter).
    const MAX_IN_FLIGHT: usize = 4096;

    /// A SocketCAN interface.
    pub struct SocketCan {
        name: String,
        socket: CanSocket,
        clock: WallClock,
        /// The wall clock when [`Self::clock`] started: kernel timestamps are wall-clock times.
        opened_at: SystemTime,
        /// Whether the kernel stamps received frames.
        kernel_stamps: bool,
        /// The latest time handed out, so that a wall-clock step never sends time backwards.
        last: BusTime,
        /// Frames sent and not yet echoed (only while transmissions are reported).
        in_flight: Option<VecDeque<Frame>>,
        transmitted: Vec<TimedFrame>,
        /// Standard, remote and error frames received and skipped.
        pub skipped: u64,
    }

    fn explain(ifname: &str, e: &io::Error) -> String {
        match e.raw_os_error() {
            Some(nix::libc::ENODEV) => format!(
                "no CAN interface named `{ifname}` on this machine (ENODEV). With an adapter: \
                 `ip link set {ifname} type can bitrate 1000000 sample-point 0.75 && ip link set up {ifname}`; \
                 without one: `modprobe vcan && ip link add dev vcan0 type vcan && ip link set up vcan0`, \
                 or use the simulated segment (the default)"
            ),
            Some(nix::libc::ENETDOWN) => {
                format!("`{ifname}` is down: `ip link set up {ifname}` first")
            }
            Some(nix::libc::EAFNOSUPPORT) => {
                "this kernel has no SocketCAN support (EAFNOSUPPORT): load the `can` and `can_raw` modules".to_owned()
            }
            _ => e.to_string(),
        }
    }

    impl SocketCan {
        /// Opens `ifname`, failing with a message that says how to create the interface when it
        /// does not exist.
        pub fn open(ifname: &str) -> Result<Self, TransportError> {
            let socket = CanSocket::open(ifname).map_err(|e| TransportError::Open {
                what: ifname.to_owned(),
                reason: explain(ifname, &e),
            })?;
            // Without SO_TIMESTAMPNS (an old kernel) frames are stamped when read.
            let kernel_stamps = socket.set_recv_timestamp(true).is_ok();
            Ok(Self {
                name: ifname.to_owned(),
                socket,
                clock: WallClock::start(),
                opened_at: SystemTime::now(),
                kernel_stamps,
                last: BusTime::ZERO,
                in_flight: None,
                transmitted: Vec::new(),
                skipped: 0,
            })
        }

        /// Whether received frames carry the kernel's timestamp.
        pub fn kernel_timestamps(&self) -> bool {
            self.kernel_stamps
        }

        /// A kernel timestamp on this transport's clock: never before the last time handed
        /// out, never after now.
        fn bus_time(&mut self, stamp: Option<SystemTime>) -> BusTime {
            let now = self.clock.now();
            let t = stamp
                .and_then(|s| s.duration_since(self.opened_at).ok())
                .map_or(now, |d| {
                    BusTime(u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
                });
            self.last = t.min(now).max(self.last);
            self.last
        }

        fn read(&mut self) -> io::Result<(CanFrame, Option<SystemTime>)> {
            if self.kernel_stamps {
                let (f, ts) = self.socket.read_frame_with_timestamps()?;
                Ok((f, ts.socket))
            } else {
                Ok((self.socket.read_frame()?, None))
            }
        }

        /// Takes a received frame: the echo of a frame in flight is a transmission (an adapter
        /// with several transmit buffers may send them out of order), anything else a
        /// reception. ASSUMPTION: no other host on the segment sends a frame identical to one
        /// of ours while ours waits; Tessera has one host per segment.
        fn take(&mut self, frame: Frame, time: BusTime) -> Option<TimedFrame> {
            let got = TimedFrame { time, frame };
            if let Some(q) = self.in_flight.as_mut()
                && let Some(k) = q.iter().position(|f| *f == frame)
            {
                q.remove(k);
                self.transmitted.push(got);
                return None;
            }
            Some(got)
        }

        fn io(&self, e: io::Error) -> TransportError {
            TransportError::Io {
                what: self.name.clone(),
                source: e,
            }
        }
    }

    impl Transport for SocketCan {
        fn name(&self) -> &str {
            &self.name
        }

        fn now(&self) -> BusTime {
            self.clock.now()
        }

        fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
            let id = ExtendedId::new(frame.id()).ok_or_else(|| TransportError::Protocol {
                what: self.name.clone(),
                reason: format!("identifier {:#x} is not 29-bit", frame.id()),
            })?;
            let f = CanFrame::new(id, frame.data()).ok_or_else(|| TransportError::Protocol {
                what: self.name.clone(),
                reason: "frame longer than 8 bytes".into(),
            })?;
            self.socket.write_frame(&f).map_err(|e| self.io(e))?;
            if let Some(q) = self.in_flight.as_mut() {
                // A frame the adapter never sent is never echoed: forget the oldest.
                if q.len() >= MAX_IN_FLIGHT {
                    q.pop_front();
                }
                q.push_back(*frame);
            }
            Ok(())
        }

        fn report_transmissions(&mut self) -> bool {
            if self.in_flight.is_none() && self.socket.set_recv_own_msgs(true).is_ok() {
                self.in_flight = Some(VecDeque::new());
            }
            self.in_flight.is_some()
        }

        fn take_transmitted(&mut self) -> Vec<TimedFrame> {
            std::mem::take(&mut self.transmitted)
        }

        fn recv_until(&mut self, deadline: BusTime) -> Result<Option<TimedFrame>, TransportError> {
            loop {
                let timeout = self.clock.until(deadline);
                match timeout {
                    Some(d) if d.is_zero() => return Ok(None),
                    Some(d) => self.socket.set_read_timeout(d).map_err(|e| self.io(e))?,
                    None => self
                        .socket
                        .set_read_timeout(std::time::Duration::from_secs(3600))
                        .map_err(|e| self.io(e))?,
                }
                match self.read() {
                    Ok((f, stamp)) => match Frame::from_embedded(&f) {
                        Ok(frame) => {
                            let time = self.bus_time(stamp);
                            if let Some(got) = self.take(frame, time) {
                                return Ok(Some(got));
                            }
                        }
                        Err(_) => self.skipped += 1,
                    },
                    Err(e)
                        if matches!(
                            e.kind(),
                            io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                        ) =>
                    {
                        if timeout.is_some() && self.clock.now() >= deadline {
                            return Ok(None);
                        }
                    }
                    Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                    Err(e) => return Err(self.io(e)),
                }
            }
        }
    }
}

#[cfg(not(target_os = "linux"))]
mod imp {
    use super::*;

    /// SocketCAN exists only on Linux.
    pub struct SocketCan {
        name: String,
    }

    impl SocketCan {
        /// Always fails: SocketCAN is Linux-only.
        pub fn open(ifname: &str) -> Result<Self, TransportError> {
            Err(TransportError::Open {
                what: ifname.to_owned(),
                reason: "SocketCAN exists only on Linux: use slcan or the simulated segment".into(),
            })
        }
    }

    impl Transport for SocketCan {
        fn name(&self) -> &str {
            &self.name
        }
        fn now(&self) -> BusTime {
            BusTime::ZERO
        }
        fn send(&mut self, _frame: &Frame) -> Result<(), TransportError> {
            Err(TransportError::Closed(self.name.clone()))
        }
        fn recv_until(&mut self, _d: BusTime) -> Result<Option<TimedFrame>, TransportError> {
            Err(TransportError::Closed(self.name.clone()))
        }
    }
}

pub use imp::SocketCan;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_interface_is_explained() {
        let err = SocketCan::open("tessera-nonexistent0")
            .err()
            .map(|e| e.to_string());
        let msg = err.unwrap_or_default();
        assert!(msg.contains("tessera-nonexistent0"), "{msg}");
        // Either the kernel lacks SocketCAN, or the interface is missing; both say what to do.
        assert!(
            msg.contains("vcan") || msg.contains("can_raw") || msg.contains("Linux"),
            "{msg}"
        );
    }
}
