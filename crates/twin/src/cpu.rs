//! CPU time of the firmware's entry points on one MCU, so that a busy CPU delays the next
//! interrupt and a tick can overrun, as on the chip.
//!
//! All application interrupts run at one NVIC priority (board-g4: TIM3 tick, FDCAN1_IT0 receive,
//! EXTI0 sync, PVD), so none preempts another: an interrupt that arrives while the CPU is busy
//! waits, and the CPU works through them one after the other. The timer raises the tick every
//! 500 us; if the previous tick's interrupt is still pending when the next one comes (the CPU
//! busy for a whole period), one tick is lost. The firmware sees the late or lost tick in its
//! own clock (`check_overrun`: a gap of more than two periods latches `TICK_OVERRUN` and sends a
//! fault report), so an overrun is visible to the host the way it is on hardware.
//!
//! # Costs (instructions, QEMU `-icount shift=0` on a Cortex-M4, release build)
//!
//! Tick, per state: BENCHMARKS.md "Firmware (Cortex-M4, QEMU instruction counts)",
//! `crates/firmware/qemu/run.sh`: holding 911, one axis moving 1039, both moving 1213, datum
//! 1054 (means). CAN receive handler, per request: the same section, `can_rx` rows
//! (`crates/firmware/qemu/src/bin/can_rx.rs`): status 1315, go-to 1360, trajectory data 487,
//! trajectory end 1387, UID search 840, get position 920, telemetry 978, identify 910; the
//! status figure stands for the commands not metered.

use tessera_protocol::{CommandCode, Frame, Id};

/// What the CPU's instructions cost and how fast it runs them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CpuCost {
    /// Core clock, Hz (PARAMETERS.md ASSUMPTION: STM32G431 at 170 MHz).
    pub clock_hz: f64,
    /// Cycles per instruction. ASSUMPTION 1.3: the QEMU counts are instructions; on the chip
    /// loads, stores and taken branches take 2 cycles, an FPU divide 14, and the ART
    /// accelerator hides most of the 4 flash wait states at 170 MHz (RM0440 3.3.3).
    pub cycles_per_instruction: f64,
    /// Exception entry and return, cycles (Cortex-M4: 12 to enter, 10 to return, ARM
    /// Cortex-M4 TRM "Exception model"; plus the RTIC lock: ASSUMPTION 30 in all).
    pub interrupt_cycles: u32,
    /// Tick instructions, both rotors held.
    pub tick_hold: u32,
    /// Tick instructions, one axis moving.
    pub tick_one_moving: u32,
    /// Tick instructions, both axes moving.
    pub tick_both_moving: u32,
    /// Tick instructions, a datum running.
    pub tick_datum: u32,
    /// Receive handler instructions per command (code, instructions); others cost
    /// [`Self::frame_default`].
    pub frame: [(CommandCode, u32); 8],
    /// Receive handler instructions of a command not in [`Self::frame`].
    pub frame_default: u32,
}

impl Default for CpuCost {
    fn default() -> Self {
        Self {
            clock_hz: 170e6,
            cycles_per_instruction: 1.3,
            interrupt_cycles: 30,
            tick_hold: 911,
            tick_one_moving: 1039,
            tick_both_moving: 1213,
            tick_datum: 1054,
            frame: [
                (CommandCode::Status, 1315),
                (CommandCode::GoToAbsolute, 1360),
                (CommandCode::TrajectoryData, 487),
                (CommandCode::TrajectoryEnd, 1387),
                (CommandCode::UidSearch, 840),
                (CommandCode::GetPosition, 920),
                (CommandCode::Telemetry, 978),
                (CommandCode::Identify, 910),
            ],
            frame_default: 1315,
        }
    }
}

/// What the firmware is doing in a tick (it picks the tick's cost).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TickLoad {
    /// Both rotors held (or off).
    Holding,
    /// One axis moving.
    OneMoving,
    /// Both axes moving.
    BothMoving,
    /// A datum sweep.
    Datum,
}

impl CpuCost {
    /// Nanoseconds of `instructions` inside one interrupt.
    pub fn interrupt_ns(&self, instructions: u32) -> u64 {
        let cycles = f64::from(instructions) * self.cycles_per_instruction
            + f64::from(self.interrupt_cycles);
        (cycles / self.clock_hz.max(1.0) * 1e9).round() as u64
    }

    /// CPU time of one tick.
    pub fn tick_ns(&self, load: TickLoad) -> u64 {
        self.interrupt_ns(match load {
            TickLoad::Holding => self.tick_hold,
            TickLoad::OneMoving => self.tick_one_moving,
            TickLoad::BothMoving => self.tick_both_moving,
            TickLoad::Datum => self.tick_datum,
        })
    }

    /// CPU time of the receive handler for `frame`.
    pub fn frame_ns(&self, frame: &Frame) -> u64 {
        let code = match Id::from_raw(frame.id()) {
            Ok(Id::Routed(h)) => Some(h.command),
            _ => None,
        };
        let n = self
            .frame
            .iter()
            .find(|(c, _)| Some(*c) == code)
            .map_or(self.frame_default, |(_, n)| *n);
        self.interrupt_ns(n)
    }

    /// CPU time of the sync-edge handler (ASSUMPTION: interrupt entry and return plus ~100
    /// instructions to latch the start; not metered).
    pub fn sync_ns(&self) -> u64 {
        self.interrupt_ns(100)
    }
}

/// Counters of one CPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CpuStats {
    /// CPU time spent in interrupts, ns.
    pub busy_ns: u64,
    /// Ticks that started late because the CPU was busy with another interrupt.
    pub late_ticks: u64,
    /// Ticks lost: the CPU was still busy when the next tick came (an overrun).
    pub lost_ticks: u64,
    /// Largest delay from a tick's timer event to its start, ns.
    pub max_tick_latency_ns: u64,
    /// Largest delay from a frame's end of frame to its handler's start, ns.
    pub max_frame_latency_ns: u64,
    /// Largest CPU time of one MCU among those accumulated, ns (one CPU: its own).
    pub max_mcu_busy_ns: u64,
}

impl CpuStats {
    /// Adds another CPU's counters (maxima of the maxima).
    pub fn accumulate(&mut self, o: &CpuStats) {
        self.busy_ns += o.busy_ns;
        self.max_mcu_busy_ns = self.max_mcu_busy_ns.max(o.max_mcu_busy_ns);
        self.late_ticks += o.late_ticks;
        self.lost_ticks += o.lost_ticks;
        self.max_tick_latency_ns = self.max_tick_latency_ns.max(o.max_tick_latency_ns);
        self.max_frame_latency_ns = self.max_frame_latency_ns.max(o.max_frame_latency_ns);
    }
}

/// The CPU's timeline: when it is free again, and the frames waiting in the receive FIFO.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Cpu {
    /// Costs.
    pub cost: CpuCost,
    /// The CPU is busy until this instant, ns.
    pub free_at_ns: u64,
    /// Start instants of the receive handlers of frames still waiting in the FIFO, ns.
    waiting: Vec<u64>,
    /// Counters.
    pub stats: CpuStats,
}

/// How a tick fares on the CPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TickSlot {
    /// The tick runs from this instant, ns (its timer event or later).
    Runs(u64),
    /// The CPU was busy for the whole period: the tick is lost.
    Lost,
}

impl Cpu {
    /// A free CPU with these costs.
    pub fn new(cost: CpuCost) -> Self {
        Self {
            cost,
            ..Self::default()
        }
    }

    /// After a reset: nothing running, nothing waiting (counters kept).
    pub fn reset(&mut self, now_ns: u64) {
        self.free_at_ns = now_ns;
        self.waiting.clear();
    }

    /// Frames in the receive FIFO at `t_ns` (arrived, handler not started).
    pub fn fifo_len(&mut self, t_ns: u64) -> usize {
        self.waiting.retain(|&s| s > t_ns);
        self.waiting.len()
    }

    /// The tick whose timer event is at `t_ns` with period `period_ns`.
    pub fn tick(&mut self, t_ns: u64, period_ns: u64, load: TickLoad) -> TickSlot {
        if self.free_at_ns >= t_ns + period_ns {
            self.stats.lost_ticks += 1;
            return TickSlot::Lost;
        }
        let start = self.free_at_ns.max(t_ns);
        if start > t_ns {
            self.stats.late_ticks += 1;
        }
        self.stats.max_tick_latency_ns = self.stats.max_tick_latency_ns.max(start - t_ns);
        self.run(start, self.cost.tick_ns(load));
        TickSlot::Runs(start)
    }

    /// A frame's receive interrupt at `t_ns`: the instant its handler starts and ends.
    pub fn frame(&mut self, t_ns: u64, frame: &Frame) -> (u64, u64) {
        let start = self.free_at_ns.max(t_ns);
        if start > t_ns {
            self.waiting.push(start);
        }
        self.stats.max_frame_latency_ns = self.stats.max_frame_latency_ns.max(start - t_ns);
        let end = self.run(start, self.cost.frame_ns(frame));
        (start, end)
    }

    /// The sync edge at `t_ns`: when its handler starts.
    pub fn sync(&mut self, t_ns: u64) -> u64 {
        let start = self.free_at_ns.max(t_ns);
        self.run(start, self.cost.sync_ns());
        start
    }

    fn run(&mut self, start: u64, ns: u64) -> u64 {
        self.free_at_ns = start + ns;
        self.stats.busy_ns += ns;
        self.stats.max_mcu_busy_ns = self.stats.busy_ns;
        self.free_at_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_measured_tick_takes_about_nine_microseconds_at_170_mhz() {
        let c = CpuCost::default();
        // 1213 x 1.3 + 30 cycles at 170 MHz.
        assert_eq!(c.tick_ns(TickLoad::BothMoving), 9_452);
        assert_eq!(c.tick_ns(TickLoad::Holding), 7_143);
    }

    #[test]
    fn a_busy_cpu_delays_the_tick_and_loses_it_after_a_whole_period() {
        let mut cpu = Cpu::new(CpuCost::default());
        assert_eq!(
            cpu.tick(500_000, 500_000, TickLoad::Holding),
            TickSlot::Runs(500_000)
        );
        cpu.free_at_ns = 1_000_300;
        assert_eq!(
            cpu.tick(1_000_000, 500_000, TickLoad::Holding),
            TickSlot::Runs(1_000_300)
        );
        assert_eq!(cpu.stats.late_ticks, 1);
        assert_eq!(cpu.stats.max_tick_latency_ns, 300);
        cpu.free_at_ns = 2_000_000;
        assert_eq!(
            cpu.tick(1_500_000, 500_000, TickLoad::Holding),
            TickSlot::Lost
        );
        assert_eq!(cpu.stats.lost_ticks, 1);
        let mut two = CpuStats::default();
        two.accumulate(&cpu.stats);
        two.accumulate(&Cpu::new(CpuCost::default()).stats);
        assert_eq!(two.max_mcu_busy_ns, cpu.stats.busy_ns);
        assert_eq!(two.busy_ns, cpu.stats.busy_ns);
    }

    #[test]
    fn frames_wait_in_the_fifo_while_the_cpu_is_busy() {
        let mut cpu = Cpu::new(CpuCost::default());
        let f = Frame::new(0, &[]).unwrap_or_else(|e| panic!("{e}"));
        let (s0, e0) = cpu.frame(1_000, &f);
        assert_eq!(s0, 1_000);
        let (s1, _) = cpu.frame(1_100, &f);
        assert_eq!(s1, e0);
        assert_eq!(cpu.fifo_len(1_100), 1);
        assert_eq!(cpu.fifo_len(s1), 0);
    }
}
