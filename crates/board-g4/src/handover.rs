//! The last instructions of the bootloader: un-pend the NVIC, point `VTOR` at the verified
//! application, load its `MSP` and branch to its reset vector. Plain Cortex-M (ARMv7-M ARM
//! B3.2.5 `VTOR`, B3.4 NVIC), no STM32 register: the QEMU boot-chain build
//! (`crates/firmware/qemu/bootchain`) includes this file unchanged, so the code that runs there
//! is the code that runs on the G431.

use cortex_m::peripheral::{NVIC, SCB};

/// Disables and un-pends the 32 interrupt lines of NVIC word `word` (ICER, ICPR).
#[allow(unsafe_code)]
pub fn clear_nvic_word(word: usize) {
    // SAFETY: ICER and ICPR are write-1-to-clear: disabling and un-pending interrupts cannot
    // break a Rust invariant (no handler will run for them), and interrupts are masked here.
    unsafe {
        let nvic = &*NVIC::PTR;
        nvic.icer[word].write(u32::MAX);
        nvic.icpr[word].write(u32::MAX);
    }
}

/// Sets VTOR and branches to the application whose vector table is at `table`.
#[allow(unsafe_code)]
pub fn jump(scb: &mut SCB, table: u32) -> ! {
    // SAFETY: `table` is `layout::APPLICATION_VECTOR_TABLE`, the only address the bootloader
    // returns in `StartApplication`, and only after the image there verified (header, link
    // address = this table, hardware id, body CRC-32, whole-image CRC-32): its first word is
    // the application's initial stack pointer and its second its reset vector. The table is
    // 512-byte aligned as VTOR requires (asserted in layout.rs). Every peripheral and NVIC
    // line the bootloader used is reset or disabled, so re-enabling interrupts cannot run a
    // bootloader handler; `bootload` loads MSP and branches, so no Rust frame of the
    // bootloader is used afterwards.
    unsafe {
        scb.vtor.write(table);
        cortex_m::asm::dsb();
        cortex_m::asm::isb();
        cortex_m::interrupt::enable();
        cortex_m::asm::bootload(table as *const u32)
    }
}
