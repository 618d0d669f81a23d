//! Each robot its own part, the firmware only the nominal one.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use tessera_firmware::config::Config;
use tessera_twin::board::{Board, BoardConfig, POSITIONERS};
use tessera_twin::mcu::factory_config;
use tessera_twin::{AxisSpread, World};

fn board(spread: AxisSpread, seed: u64) -> Board {
    let cfg = BoardConfig {
        spread,
        ..BoardConfig::default()
    };
    Board::new(cfg, 0, 0, &[[30.0, 170.0]; POSITIONERS], seed).unwrap()
}

#[test]
fn the_firmware_is_configured_from_the_nominal_part_not_the_robot() {
    let b = board(World::Adversarial.axis_spread(), 4);
    let nominal = BoardConfig::default().axes;
    let factory = factory_config(&nominal);
    let mut ratios = Vec::new();
    for m in &b.mcus {
        assert_eq!(m.fw.config, factory);
        for (a, n) in m.axes.iter().zip(&nominal) {
            assert_ne!(a.params, *n, "a robot's true part is not the nominal one");
        }
        ratios.push(m.axes[0].params.gear.ratio);
    }
    ratios.dedup();
    assert_eq!(ratios.len(), POSITIONERS, "every robot has its own gear");
    // The factory configuration is the firmware's own default for the Orbray preset.
    assert_eq!(factory, Config::default());
}

#[test]
fn the_ideal_world_is_the_nominal_part_everywhere() {
    let b = board(World::Ideal.axis_spread(), 4);
    let nominal = BoardConfig::default().axes;
    assert!(
        b.mcus
            .iter()
            .all(|m| m.axes[0].params == nominal[0] && m.axes[1].params == nominal[1])
    );
}

#[test]
fn the_spread_leaves_the_other_draws_alone() {
    // Rotor offsets and unique ids come from the board's own stream: the ideal and the
    // adversarial board of one seed share them, so the two worlds differ only by the parts.
    let a = board(World::Ideal.axis_spread(), 9);
    let b = board(World::Adversarial.axis_spread(), 9);
    for (x, y) in a.mcus.iter().zip(&b.mcus) {
        assert_eq!(x.hw.uid, y.hw.uid);
        assert_eq!(
            x.axes[0].electrical_offset_rad,
            y.axes[0].electrical_offset_rad
        );
    }
}
