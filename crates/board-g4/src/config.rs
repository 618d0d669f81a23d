//! Every number of the board: clock tree, PWM and tick timing, CAN bit timing, ADC sampling
//! window, watchdog timeout, supply monitor level. Each is derived from the few inputs at the
//! top (crystal, core clock, PWM frequency) and checked at compile time, so a change that breaks
//! a contract of `tessera_firmware::hw` fails the build instead of the motor.

use tessera_firmware::layout::PAGE_ERASE_MAX_US;
use tessera_firmware::units::TICK_US;

/// The board's crystal (HSE). ASSUMPTION: 24 MHz, as on ST's NUCLEO-G431RB; the paper does not
/// name it. CAN needs a crystal (HSI16 is +/-1 %, too loose for 1 Mbit/s); any multiple of
/// 4 MHz keeps the 75 % sample point exact (see [`CAN_TIMING`]).
pub const HSE_HZ: u32 = 24_000_000;

/// PLL input divider M: 24 MHz / 6 = 4 MHz (RM0440 "PLL": input 2.66-8 MHz).
pub const PLL_M: u32 = 6;
/// PLL multiplier N: 4 MHz x 85 = 340 MHz VCO (RM0440: 96-344 MHz).
pub const PLL_N: u32 = 85;
/// PLL R divider: 340 / 2 = 170 MHz SYSCLK, the G431's maximum (range 1 boost).
pub const PLL_R: u32 = 2;
/// Core, AHB, APB1 and APB2 clock of the application (no bus prescalers, so every timer
/// kernel clock equals it too).
pub const SYSCLK_HZ: u32 = HSE_HZ / PLL_M * PLL_N / PLL_R;
/// Core clock of the bootloader: the crystal, no PLL (less to undo before the jump).
pub const BOOT_SYSCLK_HZ: u32 = HSE_HZ;

/// Hardware id the images for this board carry ([`tessera_protocol::image`] header) and that
/// `identify` reports.
pub const HARDWARE_ID: u16 = tessera_protocol::image::TESSERA_G431_HARDWARE_ID;

// ---------------------------------------------------------------------------------------------
// PWM and control tick (tessera_firmware::hw timing contract)

/// PWM fundamental (paper, "EMI": 20 kHz).
pub const PWM_HZ: u32 = 20_000;
/// Centre-aligned up/down counting: the counter runs 0 -> ARR -> 0 once per PWM period, so
/// ARR = f_tim / (2 f_pwm) = 4250 at 170 MHz (a step of 1/4250 = 0.024 % of the rail).
pub const PWM_ARR: u16 = (SYSCLK_HZ / (2 * PWM_HZ)) as u16;
/// PWM periods per control tick: the 2 kHz tick of the paper is every 10th counter underflow.
pub const PWM_PERIODS_PER_TICK: u16 = (TICK_US * PWM_HZ / 1_000_000) as u16;

/// ADC kernel clock: HCLK / 4, synchronous with the timers (ADC12_CCR.CKMODE = 11), so a
/// trigger always starts sampling the same number of cycles after the timer event.
pub const ADC_CLOCK_HZ: u32 = SYSCLK_HZ / 4;
/// Sampling time of the DC-link current channels, in half ADC cycles: 12.5 cycles (294 ns at
/// 42.5 MHz) for the low-impedance INA output (RM0440 "ADC sampling time", SMP = 010).
pub const CURRENT_SAMPLE_HALF_CYCLES: u32 = 25;
/// SMPx code of [`CURRENT_SAMPLE_HALF_CYCLES`].
pub const CURRENT_SAMPLE_SMP: u8 = 0b010;
/// Timer clocks per ADC clock.
const TIM_PER_ADC: u32 = SYSCLK_HZ / ADC_CLOCK_HZ;
/// Half the sampling window in timer ticks: a compare value this far before an instant centres
/// the sample on it.
pub const SAMPLE_HALF_WINDOW_TICKS: u16 = (CURRENT_SAMPLE_HALF_CYCLES * TIM_PER_ADC / 4) as u16;
/// One whole conversion (sampling + 12.5 cycles of successive approximation), timer ticks.
pub const CONVERSION_TICKS: u16 = ((CURRENT_SAMPLE_HALF_CYCLES + 25) * TIM_PER_ADC / 2) as u16;
/// Injected oversampling ratio of the DC-link current pair (`CFGR2.JOVSE`, `OVSR` = x16,
/// `OVSS` = no shift: `JDRx` holds the sum of 16 conversions, at most 16 x 4095 = 65,520). The
/// INA output is RC-filtered (`tessera_firmware::hw`, "DC-link current sampling"), so the 16
/// conversions see one voltage and average only the ADC's own noise (1 LSB -> 0.25 LSB).
pub const CURRENT_OVERSAMPLING: u16 = 16;
/// One oversampled burst: 16 back-to-back conversions, timer ticks (9.4 us).
pub const BURST_TICKS: u16 = CONVERSION_TICKS * CURRENT_OVERSAMPLING;
/// CCR6: the reference burst (the INA's REF net) starts at the counter peak.
pub const REFERENCE_COMPARE: u16 = PWM_ARR - SAMPLE_HALF_WINDOW_TICKS;
/// Latest start of the signal burst: it must end before the reference trigger, or the ADC
/// would ignore that trigger and the sequence would lose its phase. The firmware asks for the
/// counter peak (`tessera_firmware::foc::SIGNAL_AT_PEAK`), so the burst ends just before it.
pub const SIGNAL_COMPARE_MAX: u16 = REFERENCE_COMPARE - BURST_TICKS - 8;
/// Earliest start of the signal sample (CCR4 = 0 would never produce a rising edge).
pub const SIGNAL_COMPARE_MIN: u16 = 1;
/// Sampling time code of the monitor channels (VREFINT, temperature sensor): 640.5 cycles =
/// 15 us, above the 5 us minimum of the sensor (DS12589 "Temperature sensor", t_S_temp).
pub const MONITOR_SAMPLE_SMP: u8 = 0b111;

/// Microsecond clock prescaler of the application (TIM2, 32-bit, wraps at 2^32 us as the
/// `Clock` contract says).
pub const US_PRESCALER: u16 = (SYSCLK_HZ / 1_000_000 - 1) as u16;
/// The same for the bootloader's clock.
pub const BOOT_US_PRESCALER: u16 = (BOOT_SYSCLK_HZ / 1_000_000 - 1) as u16;

// ---------------------------------------------------------------------------------------------
// CAN (paper, "Signal integrity": CAN 2.0B, 1 Mbit/s, sample point 75 %)

/// CAN bit rate.
pub const CAN_BITRATE: u32 = 1_000_000;
/// Sample point, per mille of the bit.
pub const CAN_SAMPLE_POINT_PERMILLE: u32 = 750;
/// FDCAN kernel clock: the crystal directly (RCC_CCIPR.FDCANSEL = 00, also the reset value),
/// identical in the bootloader and the application.
pub const CAN_KERNEL_HZ: u32 = HSE_HZ;

/// Nominal bit timing of FDCAN1 (values as the `fdcan` crate takes them, i.e. not minus one).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CanTiming {
    /// Kernel clock divider (NBRP + 1).
    pub prescaler: u16,
    /// Time quanta from the end of the sync segment to the sample point (NTSEG1 + 1).
    pub seg1: u8,
    /// Time quanta after the sample point (NTSEG2 + 1).
    pub seg2: u8,
    /// Resynchronisation jump width (NSJW + 1).
    pub sjw: u8,
}

impl CanTiming {
    /// Time quanta per bit.
    pub const fn quanta(self) -> u32 {
        1 + self.seg1 as u32 + self.seg2 as u32
    }
    /// Sample point in per mille of the bit.
    pub const fn sample_point_permille(self) -> u32 {
        (1 + self.seg1 as u32) * 1000 / self.quanta()
    }
    /// Bit rate the timing gives from `kernel_hz`.
    pub const fn bitrate(self, kernel_hz: u32) -> u32 {
        kernel_hz / (self.prescaler as u32 * self.quanta())
    }
}

/// Bit timing for `bitrate` from `kernel_hz` with the sample point at `sample_permille`: the
/// smallest prescaler that gives a whole number of 8 to 25 quanta per bit (more quanta, finer
/// placement), seg2 the rest after the sample point, SJW = seg2 (the widest allowed, which
/// tolerates the most oscillator drift; CiA 601-3).
pub const fn can_timing(kernel_hz: u32, bitrate: u32, sample_permille: u32) -> CanTiming {
    let mut prescaler = 1;
    while prescaler <= 512 {
        if kernel_hz.is_multiple_of(prescaler * bitrate) {
            let quanta = kernel_hz / (prescaler * bitrate);
            if quanta >= 8 && quanta <= 25 {
                let before = quanta * sample_permille / 1000; // sync + seg1
                let seg2 = quanta - before;
                return CanTiming {
                    prescaler: prescaler as u16,
                    seg1: (before - 1) as u8,
                    seg2: seg2 as u8,
                    sjw: seg2 as u8,
                };
            }
        }
        prescaler += 1;
    }
    // No exact timing: an impossible value that the assertions below reject at compile time.
    CanTiming {
        prescaler: 0,
        seg1: 0,
        seg2: 0,
        sjw: 0,
    }
}

/// FDCAN1 nominal timing: 24 MHz kernel, prescaler 1, 24 quanta = 1 sync + 17 + 6:
/// 1 Mbit/s, sample point 18/24 = 75.0 % exactly, SJW 6 (tolerates 0.98 % clock mismatch,
/// far above two 50 ppm crystals).
pub const CAN_TIMING: CanTiming = can_timing(CAN_KERNEL_HZ, CAN_BITRATE, CAN_SAMPLE_POINT_PERMILLE);

// ---------------------------------------------------------------------------------------------
// Watchdog and supply monitor

/// IWDG timeout: 50 ms, as `tessera_firmware::hw::Watchdog` suggests.
pub const WATCHDOG_TIMEOUT_MS: u32 = 50;
/// Fastest LSI of the G4 (DS12589 "LSI oscillator characteristics": 29.5-34 kHz; the HAL
/// computes the reload from the 32 kHz typical).
pub const LSI_MAX_HZ: u32 = 34_000;
/// Shortest real timeout (fast LSI), microseconds.
pub const WATCHDOG_MIN_US: u32 = WATCHDOG_TIMEOUT_MS * 1000 * 32_000 / LSI_MAX_HZ;

/// PVD level: PWR_CR2.PLS = 111, the external input PVD_IN (PB7) compared with VREFINT
/// (1.212 V typ., DS12589 "Embedded internal voltage reference"; RM0440 "PVD"). PB7 sees the
/// 12 V input through a divider (ASSUMPTION: 130 kOhm / 20 kOhm, 1.6 V at 12 V) so the warning
/// fires when the input falls through ~9.1 V, milliseconds before the 3.3 V rail sags: the twin
/// showed that the paper's 2.9 V level on VDD (PLS = 110) leaves ~130 us, too little for the
/// 4 x 82 us position save with 21 MCUs on the rail (BENCHMARKS "Digital twin"). Set
/// `PVD_LEVEL = 0b110` (VPVD6, ~2.9 V on VDD) on a board without the divider.
pub const PVD_LEVEL: u8 = 0b111;

/// How long a reboot waits for the transmit queue to drain (the acknowledgement of
/// `reboot_to_bootloader` must reach the host) before it resets anyway: 20 ms is over 100
/// frames at 1 Mbit/s, so only a dead bus hits it.
pub const REBOOT_DRAIN_US: u32 = 20_000;

const _: () = {
    assert!(SYSCLK_HZ == 170_000_000);
    assert!(HSE_HZ / PLL_M >= 2_660_000 && HSE_HZ / PLL_M <= 8_000_000);
    assert!(HSE_HZ / PLL_M * PLL_N >= 96_000_000 && HSE_HZ / PLL_M * PLL_N <= 344_000_000);
    // 20 kHz exactly, and the tick exactly 10 PWM periods (hw.rs timing contract).
    assert!(SYSCLK_HZ.is_multiple_of(2 * PWM_HZ));
    assert!(PWM_PERIODS_PER_TICK == 10);
    assert!(PWM_PERIODS_PER_TICK as u32 * 1_000_000 / PWM_HZ == TICK_US);
    assert!(ADC_CLOCK_HZ <= 60_000_000); // DS12589: f_ADC <= 60 MHz
    assert!(SIGNAL_COMPARE_MAX > PWM_ARR / 2);
    // CAN: exactly 1 Mbit/s and 75 %.
    assert!(CAN_TIMING.prescaler > 0);
    assert!(CAN_TIMING.bitrate(CAN_KERNEL_HZ) == CAN_BITRATE);
    assert!(CAN_TIMING.prescaler as u32 * CAN_TIMING.quanta() * CAN_BITRATE == CAN_KERNEL_HZ);
    assert!(CAN_TIMING.sample_point_permille() == CAN_SAMPLE_POINT_PERMILLE);
    // The watchdog outlasts the longest flash stall plus one tick (hw.rs Watchdog contract).
    assert!(WATCHDOG_MIN_US > PAGE_ERASE_MAX_US + TICK_US);
    assert!(US_PRESCALER == 169 && BOOT_US_PRESCALER == 23);
};
