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

fn at<'a>(marks: &'a [PhaseMark], name: &str) -> Option<&'a PhaseMark> {
    marks.iter().find(|m| m.name == name)
}

/// Prints the cold-boot meter (`meter: ...` line of a cold boot) and, for each named update,
/// its phases (`image_len` bytes installed).
pub fn print(cold: &str, updates: &[(&str, &[PhaseMark], usize)]) {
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
        "    hand-over (UART, SysTick, NVIC off, VTOR, MSP, branch) to the application's first instruction {}",
        instr(entry.wrapping_sub(handover))
    );
    println!(
        "    application reset handler to its first tick done {} (Positioner::boot {}, first on_tick {}; the rest: RAM init, the checks, the harness's text lines)",
        instr(first_tick.wrapping_sub(entry).wrapping_sub(app_idle)),
        instr(get("positioner-boot")),
        instr(get("on-tick"))
    );
    for (name, marks, image_len) in updates {
        print_update(name, marks, *image_len);
    }
}

fn print_update(name: &str, marks: &[PhaseMark], image_len: usize) {
    let kb = image_len as f64 / 1024.0;
    let copied = at(marks, "Cleaning").map_or(0, |m| m.app.0);
    println!(
        "meter: {name}, {image_len} B image, {copied} slot pages rewritten (instructions in the bootloader)"
    );
    // Frame handling only (on_can_frame): the main loop's wake-ups in between are idle-time
    // polls whose number depends on how fast the host feeds the stream.
    if let (Some(r), Some(c)) = (at(marks, "Receiving"), at(marks, "Complete")) {
        let (n, clocks) = (
            c.frames - r.frames,
            c.frame_clocks.wrapping_sub(r.frame_clocks),
        );
        let per = instr(clocks) as f64 / f64::from(n.max(1));
        println!(
            "  receive: {n} chunk frames, {} instructions in on_can_frame ({per:.0} per chunk, {:.0} per KB)",
            instr(clocks),
            instr(clocks) as f64 / kb
        );
    }
    if let (Some(c), Some(i)) = (at(marks, "Complete"), at(marks, "Installing")) {
        println!(
            "  update_end (verify the staged image, record the install): {} instructions",
            instr(i.frame_clocks.wrapping_sub(c.frame_clocks))
        );
    }
    // Install and clean-up run in `poll` back to back (no sleep, no frame in between).
    let rows = [
        (
            "install (compare, copy, verify the slot, stamp)",
            "Installing",
            "Cleaning",
            true,
        ),
        (
            "clean-up (erase the staging pages)",
            "Cleaning",
            "Verified",
            false,
        ),
    ];
    for (what, from, to, per_kb) in rows {
        if let (Some(a), Some(b)) = (at(marks, from), at(marks, to)) {
            let n = instr(b.busy.wrapping_sub(a.busy));
            if per_kb {
                println!("  {what}: {n} instructions ({:.0} per KB)", n as f64 / kb);
            } else {
                println!("  {what}: {n} instructions");
            }
        }
    }
}
