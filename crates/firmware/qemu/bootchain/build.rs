//! Linker scripts of the boot chain, written from `tessera_firmware::layout` (with the
//! `qemu-mps2` feature) so that the binaries sit exactly where the layout says:
//!
//! - `boot`: the bootloader pages at `FLASH_BASE` (0x2100_0000, the file-backed PSRAM);
//! - `app_v1`, `app_v2`: the application body at `APPLICATION_VECTOR_TABLE`, to the slot end.
//!
//! RAM is the 4 MB SSRAM2/3 at 0x2000_0000 (QEMU `hw/arm/mps2.c`), minus its top 256 bytes,
//! which hold the registers that survive a system reset (see `src/mps2.rs`). The bootloader's
//! stack is the lower 1 MB only, so that the application's `MSP` after the jump (just under
//! 0x2040_0000 - 256) is told apart from the bootloader's (under 0x2010_0000).
use std::{env, fs, path::PathBuf};

use tessera_firmware::layout;

const RAM: u32 = 0x2000_0000;
const RAM_LEN: u32 = 4 * 1024 * 1024 - 256;
const BOOT_RAM_LEN: u32 = 1024 * 1024;

fn write(dir: &PathBuf, origin: u32, length: u32, ram_len: u32) {
    let _ = fs::create_dir_all(dir);
    let text = format!(
        "MEMORY\n{{\n  FLASH : ORIGIN = {origin:#010x}, LENGTH = {length:#x}\n  RAM : ORIGIN = {RAM:#010x}, LENGTH = {ram_len:#x}\n}}\n"
    );
    let _ = fs::write(dir.join("memory.x"), text);
}

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").unwrap_or_default());
    // Every IRQ line the vector table names but a binary does not handle: the default handler.
    let _ = fs::write(out.join("device.x"), "PROVIDE(UART0RX = DefaultHandler);\n");
    println!("cargo:rustc-link-search={}", out.display());
    let boot = out.join("boot");
    write(
        &boot,
        layout::FLASH_BASE + layout::BOOTLOADER.start_offset(),
        layout::BOOTLOADER.len_bytes(),
        BOOT_RAM_LEN,
    );
    println!("cargo:rustc-link-arg-bin=boot=-L{}", boot.display());
    let app = out.join("app");
    let app_end = layout::FLASH_BASE + layout::APPLICATION.end_offset();
    write(
        &app,
        layout::APPLICATION_VECTOR_TABLE,
        app_end - layout::APPLICATION_VECTOR_TABLE,
        RAM_LEN,
    );
    for bin in ["app_v1", "app_v2"] {
        println!("cargo:rustc-link-arg-bin={bin}=-L{}", app.display());
    }
    println!("cargo:rerun-if-changed=build.rs");
}
