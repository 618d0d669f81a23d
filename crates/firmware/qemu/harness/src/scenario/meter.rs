//! The boot path's figures, from the guest's clock readings. The clock is the AN386 dual timer
//! at 25 MHz of QEMU's virtual time; with `-icount shift=0` one instruction takes one virtual
//! nanosecond, so a *busy* clock (not spent in `WFI`) is 40 instructions, to within one clock
//! (40 instructions) per reading. Idle clocks are waiting (the boot window, the first tick's
//! period) and count only as time.

use super::cuts::PhaseMark;
use crate::node::field;

/// Nanoseconds (= instructions, when busy) per clock.
const NS_PER_CLOCK: u64 = 1_000_000_000 / 25_000_000;

fn instr(clocks: u32) -> u64 {
    u64::from(clocks) * NS_PER_CLOCK
}

fn busy_between(marks: &[PhaseMark], from: &str, to: &str) -> Option<u32> {
    let at = |n: &str| marks.iter().find(|m| m.name == n).map(|m| m.busy);
    Some(at(to)?.wrapping_sub(at(from)?))
}

/// Prints the cold-boot meter (`meter: ...` line of the first boot) and the update's phases
/// (`image_len` bytes installed).
pub fn print(cold: &str, marks: &[PhaseMark], image_len: usize) {
    let get = |k: &str| field(cold, k).unwrap_or(0);
    let (decision, handover, boot_idle) = (get("decision"), get("handover"), get("boot-idle"));
    let (entry, first_tick, app_idle) = (get("entry"), get("first-tick"), get("app-idle"));
    let busy = first_tick.wrapping_sub(boot_idle).wrapping_sub(app_idle);
    println!("meter: cold boot (bootloader clock start -> end of the application's first tick)");
    println!(
        "  virtual time {:.3} ms ({} ms of it the boot window and the tick period, asleep)",
        instr(first_tick) as f64 / 1e6,
        (instr(boot_idle) + instr(app_idle)) / 1_000_000
    );
    println!("  instructions executed {} in all:", instr(busy));
    println!(
        "    reset decision (Bootloader::boot: boot status, configuration, image CRC-32s) {}",
        instr(decision)
    );
    println!(
        "    bootloader until the hand-over (decision, window polls) {}",
        instr(handover.wrapping_sub(boot_idle))
    );
    println!(
        "    hand-over to the application's main (NVIC, SysTick, VTOR, MSP, runtime init) {}",
        instr(entry.wrapping_sub(handover))
    );
    println!(
        "    application main to its first tick done (checks, Positioner::boot, one on_tick) {}",
        instr(first_tick.wrapping_sub(entry).wrapping_sub(app_idle))
    );
    let kb = image_len as f64 / 1024.0;
    println!("meter: update of a {image_len} B image in the bootloader (busy instructions)");
    let rows = [
        (
            "receive (chunks programmed into staging)",
            "Receiving",
            "Complete",
            true,
        ),
        (
            "update_end (verify staged image, record)",
            "Complete",
            "Installing",
            false,
        ),
        (
            "install (copy into the slot, verify, stamp)",
            "Installing",
            "Cleaning",
            true,
        ),
        ("clean-up (erase staging)", "Cleaning", "Verified", false),
    ];
    for (what, from, to, per_kb) in rows {
        if let Some(c) = busy_between(marks, from, to) {
            let n = instr(c);
            if per_kb {
                println!("  {what}: {n} ({:.0} per KB)", n as f64 / kb);
            } else {
                println!("  {what}: {n}");
            }
        }
    }
}
