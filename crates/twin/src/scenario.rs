//! Scenarios on a single-board segment driven over its real CAN interface: requests with their
//! replies, a datum with the DC-link current trace, the power budget. The CLI, the validation
//! tests and the benchmarks use these.

use tessera_protocol::msg::types::{Axes, AxisDrive, Trigger};
use tessera_protocol::trajectory::TrajectoryUpload;
use tessera_protocol::{
    Address, JointAngle, Message, NodeId, Reply, ReplyCode, Request, Seq, decode,
};

use crate::board::{Board, BoardConfig, POSITIONERS};
use crate::error::TwinError;
use crate::mcu::Mcu;
use crate::power::BoardPower;
use crate::segment::{Segment, TICK_NS};

/// A segment with one board (module 0, board 0) and a host.
#[derive(Debug, Clone)]
pub struct Bench {
    /// The segment.
    pub seg: Segment,
    seq: u8,
}

/// One tick of a datum trace.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TracePoint {
    /// Virtual time since the datum command, s.
    pub time_s: f64,
    /// The firmware's low-passed DC-link current, mA (telemetry).
    pub filtered_ma: f64,
    /// The firmware's per-tick reading of the mean DC-link current, mA (what its datum and
    /// collision detectors see).
    pub raw_ma: f64,
    /// The datum detector's free-motion baseline at the tick's stator angle (its sextant-phase
    /// bin), mA (0 while it has not started learning).
    pub baseline_ma: f64,
    /// True mean DC-link current of the tick's last PWM period, mA.
    pub true_mean_ma: f64,
    /// True joint angle, degrees.
    pub joint_deg: f64,
    /// Stator field lead over the rotor, electrical degrees.
    pub lead_deg: f64,
}

/// The outcome of a datum.
#[derive(Debug, Clone, PartialEq)]
pub struct DatumTrace {
    /// Positioner and axis (0 alpha, 1 beta).
    pub positioner: usize,
    /// Axis index.
    pub axis: usize,
    /// One point per tick.
    pub points: Vec<TracePoint>,
    /// Whether the firmware reported the datum done.
    pub found: bool,
    /// The peak current the firmware recorded, mA.
    pub peak_ma: f64,
    /// Tick index of the end of the datum (back-off started), if found.
    pub done_tick: Option<usize>,
}

impl Bench {
    /// Builds and powers a board with robots at `joints_deg` (21 pairs) and lets it boot. The
    /// bench is a board-test station: it programs node ids (0, 0, 0-20) into the MCUs itself
    /// (whatever `config.preassign_ids` says), so its requests are addressed from the start.
    pub fn new(
        mut config: BoardConfig,
        joints_deg: &[[f64; 2]],
        seed: u64,
    ) -> Result<Self, TwinError> {
        config.preassign_ids = true;
        let board = Board::new(config, 0, 0, joints_deg, seed)?;
        let mut seg = Segment::new(0, vec![board], seed);
        seg.power_on();
        let mut b = Self { seg, seq: 0 };
        // The bootloader's 200 ms boot window, then the application boots.
        for _ in 0..2000 {
            if b.board().mcus.iter().all(Mcu::in_application) {
                break;
            }
            b.advance_ticks(1);
        }
        b.advance_ticks(4);
        if !b.board().mcus.iter().all(Mcu::in_application) {
            return Err(TwinError::Timeout {
                what: "application start",
                limit_s: 1.0,
            });
        }
        Ok(b)
    }

    /// Every robot at the same joint angles.
    pub fn uniform(
        config: BoardConfig,
        alpha_deg: f64,
        beta_deg: f64,
        seed: u64,
    ) -> Result<Self, TwinError> {
        Self::new(config, &[[alpha_deg, beta_deg]; POSITIONERS], seed)
    }

    /// The board.
    pub fn board(&self) -> &Board {
        &self.seg.boards[0]
    }

    /// The board, mutable.
    pub fn board_mut(&mut self) -> &mut Board {
        &mut self.seg.boards[0]
    }

    /// True while any axis of the board is still in a datum sweep.
    pub fn datum_running(&self) -> bool {
        self.board().mcus.iter().any(|m| {
            m.fw.axes
                .iter()
                .any(|a| matches!(a.motion, tessera_firmware::axis::Motion::Datum { .. }))
        })
    }

    /// Advances `n` ticks.
    pub fn advance_ticks(&mut self, n: u64) {
        self.seg.advance(n * TICK_NS);
    }

    /// Node id of positioner `p`.
    pub fn node(p: usize) -> Result<NodeId, TwinError> {
        NodeId::new(0, 0, p as u8).map_err(|e| TwinError::Protocol(e.to_string()))
    }

    /// Sends `req` to `address`, then runs until the reply with the same sequence arrives
    /// (at most 50 ms: a node whose CPU is stalled by a 22 ms page erase answers late).
    /// Returns `None` for a request that is not answered.
    pub fn request(
        &mut self,
        address: Address,
        req: Request,
    ) -> Result<Option<(ReplyCode, Reply)>, TwinError> {
        self.seq = (self.seq + 1) & 63;
        let seq = Seq::wrapping(u32::from(self.seq));
        let m =
            Message::request(address, seq, req).map_err(|e| TwinError::Protocol(e.to_string()))?;
        self.seg.send(m.to_frame());
        for _ in 0..100 {
            self.advance_ticks(1);
            for r in self.seg.take_received() {
                if let Ok(Message::Reply { header, reply }) = decode(&r.frame)
                    && header.seq == seq
                    && header.command == req.command()
                {
                    return Ok(Some((header.reply, reply)));
                }
            }
        }
        Ok(None)
    }

    /// Sends `req` to positioner `p` and requires an `Ok` reply.
    pub fn ok(&mut self, p: usize, req: Request) -> Result<Reply, TwinError> {
        match self.request(Address::Node(Self::node(p)?), req)? {
            Some((ReplyCode::Ok, r)) => Ok(r),
            Some((code, _)) => Err(TwinError::Refused {
                command: format!("{:?}", req.command()),
                code: format!("{code:?}"),
            }),
            None => Err(TwinError::Timeout {
                what: "reply",
                limit_s: 0.02,
            }),
        }
    }

    /// Declares each robot's true joint angles to its firmware (`set_position`, as after a
    /// calibration), engages the hold vector, and raises the collision threshold to
    /// `collision_ma` (the rise above the free-motion baseline that counts as a collision
    /// excursion; 1000 disables the detector).
    pub fn declare_true_positions(&mut self, collision_ma: u16) -> Result<(), TwinError> {
        for p in 0..POSITIONERS {
            let j = self.board().mcu(p)?.joints_deg();
            let units = |d: f64| JointAngle((d * 2000.0).round() as i32);
            self.ok(
                p,
                Request::SetPosition {
                    alpha: units(j[0]),
                    beta: units(j[1]),
                },
            )?;
            self.ok(
                p,
                Request::DriveMode {
                    alpha: AxisDrive::Hold,
                    beta: AxisDrive::Hold,
                },
            )?;
            self.ok(
                p,
                Request::SetCurrentLimits {
                    drive_ma: 0,
                    hold_ma: 0,
                    collision_ma,
                    collision_ticks: 0,
                },
            )?;
        }
        self.advance_ticks(200);
        Ok(())
    }

    /// Uploads `up` to positioner `p` over CAN and waits until it is stored.
    pub fn upload(&mut self, p: usize, up: &TrajectoryUpload) -> Result<(), TwinError> {
        self.ok(p, Request::TrajectoryBegin(up.begin()))?;
        let node = Address::Node(Self::node(p)?);
        for (index, d) in up.data() {
            let words = [
                u32::from_le_bytes([d[0], d[1], d[2], d[3]]),
                u32::from_le_bytes([d[4], d[5], d[6], d[7]]),
            ];
            let m = Message::request(
                node,
                Seq::wrapping(0),
                Request::TrajectoryData { index, words },
            )
            .map_err(|e| TwinError::Protocol(e.to_string()))?;
            self.seg.send(m.to_frame());
        }
        self.ok(p, Request::TrajectoryEnd { crc32: up.crc32() })?;
        self.advance_ticks(20);
        Ok(())
    }

    /// Arms `slot` on positioner `p` for the sync line.
    pub fn arm_sync(&mut self, p: usize, slot: u8) -> Result<(), TwinError> {
        self.ok(
            p,
            Request::Arm {
                slot,
                trigger: Trigger::SyncLine,
            },
        )
        .map(|_| ())
    }

    /// Datums `axis` of positioner `p` over CAN and records the trace until the firmware's
    /// datum ends (or `limit_s` of virtual time).
    pub fn datum(&mut self, p: usize, axis: usize, limit_s: f64) -> Result<DatumTrace, TwinError> {
        let axes = if axis == 0 { Axes::Alpha } else { Axes::Beta };
        self.ok(p, Request::Datum { axes })?;
        let mut trace = DatumTrace {
            positioner: p,
            axis,
            points: Vec::new(),
            found: false,
            peak_ma: 0.0,
            done_tick: None,
        };
        let ticks = (limit_s * 2000.0) as usize;
        // The reading of a tick was drawn under the field written by the tick before.
        let mut read_under = self.board().mcu(p)?.fw.axes[axis].last_angle;
        for k in 0..ticks {
            self.advance_ticks(1);
            let m = self.board().mcu(p)?;
            let a = &m.fw.axes[axis];
            let phys = &m.axes[axis];
            let field = f64::from(a.last_angle.to_deg()).to_radians();
            let lead = (field - phys.rotor_electrical_rad())
                .to_degrees()
                .rem_euclid(360.0);
            trace.points.push(TracePoint {
                time_s: (k + 1) as f64 / 2000.0,
                filtered_ma: f64::from(a.current.value_ma()),
                raw_ma: f64::from(a.current.raw_ma()),
                baseline_ma: 0.0,
                true_mean_ma: m.last_output[axis].integrals.mean_dc_link_a * 1e3,
                joint_deg: phys.joint_deg(),
                lead_deg: if lead > 180.0 { lead - 360.0 } else { lead },
            });
            let datum_running = matches!(a.motion, tessera_firmware::axis::Motion::Datum { .. });
            if let tessera_firmware::axis::Motion::Datum { detector, .. } = &a.motion
                && let Some(p) = trace.points.last_mut()
            {
                p.baseline_ma = if detector.baseline_ma() > 0.0 {
                    f64::from(detector.expected_ma(read_under))
                } else {
                    0.0
                };
            }
            read_under = a.last_angle;
            if !datum_running {
                trace.found = a.datumed && !a.datum_failed;
                trace.peak_ma = f64::from(a.datum_peak_ma);
                trace.done_tick = Some(k);
                // Let the back-off finish so the axis ends at rest.
                for _ in 0..1000 {
                    if !self.board().mcu(p)?.fw.axes[axis].is_moving() {
                        break;
                    }
                    self.advance_ticks(1);
                }
                break;
            }
        }
        Ok(trace)
    }

    /// Mean board power over `ticks` from now.
    pub fn measure_power(&mut self, ticks: u64) -> (BoardPower, f64) {
        self.board_mut().power = Default::default();
        self.advance_ticks(ticks);
        let m = &self.board().power;
        (m.mean(), m.peak_input_w)
    }
}

impl DatumTrace {
    /// CSV: one line per tick.
    pub fn to_csv(&self) -> String {
        let mut s = String::from(
            "time_s,filtered_ma,raw_ma,baseline_ma,true_mean_ma,joint_deg,field_lead_deg\n",
        );
        for p in &self.points {
            s.push_str(&format!(
                "{:.4},{:.3},{:.3},{:.3},{:.3},{:.5},{:.2}\n",
                p.time_s,
                p.filtered_ma,
                p.raw_ma,
                p.baseline_ma,
                p.true_mean_ma,
                p.joint_deg,
                p.lead_deg
            ));
        }
        s
    }

    /// An SVG plot of the DC-link current against time (the paper's "I_m under collision
    /// conditions" figure), with the joint angle and the detected peak marked.
    pub fn to_svg(&self) -> String {
        let (w, h, m) = (900.0, 420.0, 60.0);
        let t_max = self.points.last().map_or(1.0, |p| p.time_s).max(1e-3);
        // The current axis spans the readings once the drive amplitude is on (the first
        // ticks ramp up from the hold current): the excursions of a few mA must show.
        let settled = self.points.iter().skip(self.points.len().min(40));
        let (lo, hi) = settled.fold((f64::MAX, f64::MIN), |(a, b), p| {
            (
                a.min(p.raw_ma.min(p.filtered_ma)),
                b.max(p.raw_ma.max(p.filtered_ma)),
            )
        });
        let (lo, hi) = if lo <= hi { (lo, hi) } else { (0.0, 1.0) };
        let pad = 0.1 * (hi - lo).max(1.0);
        let (i_min, i_max) = (lo - pad, hi + pad);
        let x = |t: f64| m + (w - 2.0 * m) * t / t_max;
        let y = |i: f64| h - m - (h - 2.0 * m) * (i - i_min) / (i_max - i_min).max(1e-9);
        let poly = |f: &dyn Fn(&TracePoint) -> f64| {
            self.points
                .iter()
                .map(|p| format!("{:.1},{:.1}", x(p.time_s), y(f(p))))
                .collect::<Vec<_>>()
                .join(" ")
        };
        let mut s = format!(
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" font-family=\"sans-serif\" font-size=\"12\">\n"
        );
        s.push_str(&format!(
            "<rect width=\"{w}\" height=\"{h}\" fill=\"white\"/>\n"
        ));
        s.push_str(&format!("<text x=\"{m}\" y=\"24\" font-size=\"15\">I_m under collision conditions: datum of positioner {} axis {} (twin)</text>\n", self.positioner, if self.axis == 0 { "alpha" } else { "beta" }));
        s.push_str(&format!(
            "<line x1=\"{m}\" y1=\"{}\" x2=\"{}\" y2=\"{}\" stroke=\"black\"/>\n",
            h - m,
            w - m,
            h - m
        ));
        s.push_str(&format!(
            "<line x1=\"{m}\" y1=\"{m}\" x2=\"{m}\" y2=\"{}\" stroke=\"black\"/>\n",
            h - m
        ));
        for k in 0..=5 {
            let t = t_max * f64::from(k) / 5.0;
            let i = i_min + (i_max - i_min) * f64::from(k) / 5.0;
            s.push_str(&format!(
                "<text x=\"{:.1}\" y=\"{}\" text-anchor=\"middle\">{t:.2}</text>\n",
                x(t),
                h - m + 18.0
            ));
            s.push_str(&format!(
                "<text x=\"{}\" y=\"{:.1}\" text-anchor=\"end\">{i:.0}</text>\n",
                m - 6.0,
                y(i) + 4.0
            ));
        }
        s.push_str(&format!(
            "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">time since datum command (s)</text>\n",
            w / 2.0,
            h - 14.0
        ));
        s.push_str(&format!("<text x=\"16\" y=\"{}\" transform=\"rotate(-90 16 {})\" text-anchor=\"middle\">DC-link current I_m (mA)</text>\n", h / 2.0, h / 2.0));
        let clamp = |v: f64| v.clamp(i_min, i_max);
        s.push_str(&format!(
            "<polyline fill=\"none\" stroke=\"#1f5fbf\" stroke-width=\"1.0\" points=\"{}\"/>\n",
            poly(&|p| clamp(p.raw_ma))
        ));
        let baseline: Vec<String> = self
            .points
            .iter()
            .filter(|p| p.baseline_ma > 0.0)
            .map(|p| format!("{:.1},{:.1}", x(p.time_s), y(clamp(p.baseline_ma))))
            .collect();
        s.push_str(&format!(
            "<polyline fill=\"none\" stroke=\"#e08a00\" stroke-width=\"1.6\" points=\"{}\"/>\n",
            baseline.join(" ")
        ));
        // The true joint angle on its own scale (right), to show where the stop is reached.
        let j_min = self
            .points
            .iter()
            .map(|p| p.joint_deg)
            .fold(f64::MAX, f64::min);
        let j_max = self
            .points
            .iter()
            .map(|p| p.joint_deg)
            .fold(f64::MIN, f64::max);
        let yj = |d: f64| h - m - (h - 2.0 * m) * (d - j_min) / (j_max - j_min).max(1e-6);
        let joint: Vec<String> = self
            .points
            .iter()
            .map(|p| format!("{:.1},{:.1}", x(p.time_s), yj(p.joint_deg)))
            .collect();
        s.push_str(&format!(
            "<polyline fill=\"none\" stroke=\"#2a9d4b\" stroke-width=\"1.2\" points=\"{}\"/>\n",
            joint.join(" ")
        ));
        s.push_str(&format!("<text x=\"{}\" y=\"{:.1}\" fill=\"#2a9d4b\" text-anchor=\"end\">joint {j_max:.2} deg</text>\n", w - m, yj(j_max) - 4.0));
        s.push_str(&format!("<text x=\"{}\" y=\"{:.1}\" fill=\"#2a9d4b\" text-anchor=\"end\">joint {j_min:.2} deg</text>\n", w - m, yj(j_min) + 14.0));
        if let Some(k) = self.done_tick.and_then(|k| self.points.get(k)) {
            let xk = x(k.time_s);
            s.push_str(&format!(
                "<line x1=\"{xk:.1}\" y1=\"{m}\" x2=\"{xk:.1}\" y2=\"{}\" stroke=\"#c03030\" stroke-dasharray=\"4 3\"/>\n",
                h - m
            ));
            let (anchor, tx) = if xk > w / 2.0 {
                ("end", xk - 4.0)
            } else {
                ("start", xk + 4.0)
            };
            s.push_str(&format!(
                "<text x=\"{tx:.1}\" y=\"{}\" fill=\"#c03030\" text-anchor=\"{anchor}\">stall (first pole slip) detected at {:.1} mA</text>\n",
                h - m - 8.0,
                self.peak_ma
            ));
        }
        s.push_str(&format!(
            "<text x=\"{}\" y=\"{}\" fill=\"#1f5fbf\">per-tick mean DC-link reading</text>\n",
            w - m - 210.0,
            m + 14.0
        ));
        s.push_str(&format!(
            "<text x=\"{}\" y=\"{}\" fill=\"#e08a00\">free-motion baseline (detector)</text>\n",
            w - m - 210.0,
            m + 30.0
        ));
        s.push_str("</svg>\n");
        s
    }
}
