//! The command set: one code per message kind, in arbitration-priority order.
//!
//! The code sits in the identifier's most significant bits, so a numerically lower code wins
//! CAN arbitration: stop first, then unsolicited collision and fault reports, then motion, then
//! configuration and node management, then bootloader traffic, and telemetry last.
//!
//! [`CommandInfo`] gives every code its flags (who sends it, whether a group may receive it,
//! whether it is answered, whether the application or the bootloader understands it, whether a
//! repeat is harmless). The host's safety rules, its retry policy and the DBC export all read
//! this one table.

/// Which firmware understands a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Runs {
    /// The positioner application only.
    Application,
    /// The bootloader only.
    Bootloader,
    /// Both programs (identification, node management, telemetry of the mode).
    Both,
}

/// Who originates a message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Origin {
    /// The host sends a request; the node answers with a reply of the same code
    /// (unless [`CommandInfo::replies`] is false).
    Host,
    /// The node sends it on its own (reports).
    Node,
}

/// What repeating a request does when the host cannot tell whether the first attempt arrived
/// (its reply was lost): the host's retry policy reads this instead of a list of its own.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Repeat {
    /// A repeat has the same effect and the same answer as the first attempt (reads, absolute
    /// writes, stop).
    Harmless,
    /// A repeat is safe, but a node on which the first attempt took effect may refuse it; the
    /// refusal's status shows that state ([`CommandCode::already_done`]), which the host takes
    /// as success.
    IfDone,
    /// Never repeated: a second attempt would act again on the state the first one changed
    /// (relative moves), start robots late against their neighbours (start), or is not
    /// answered at all (data frames, reports).
    Never,
}

/// Static facts about a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CommandInfo {
    /// The code.
    pub code: CommandCode,
    /// Name used in logs, the DBC file and `tessera protocol decode`.
    pub name: &'static str,
    /// Who originates it.
    pub origin: Origin,
    /// Which program handles it.
    pub runs: Runs,
    /// A group address (board, module, segment) may be used.
    pub broadcast: bool,
    /// The node answers every request with a reply frame.
    pub replies: bool,
    /// It moves an axis (refused when not datumed, over temperature, or faulted).
    pub moves: bool,
    /// Whether the host may repeat it after a lost reply.
    pub repeat: Repeat,
}

macro_rules! commands {
    ($( $code:literal $variant:ident $name:literal $origin:ident $runs:ident
        bcast=$b:literal reply=$r:literal moves=$m:literal repeat=$rep:ident
        $doc:literal ;)*) => {
        /// A command code (bits 28..22 of the identifier). Lower codes win arbitration.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
        #[repr(u8)]
        pub enum CommandCode {
            $( #[doc = $doc] $variant = $code, )*
        }

        /// Every command, in code order.
        pub const COMMANDS: &[CommandInfo] = &[
            $( CommandInfo {
                code: CommandCode::$variant, name: $name, origin: Origin::$origin,
                runs: Runs::$runs, broadcast: $b, replies: $r, moves: $m,
                repeat: Repeat::$rep,
            }, )*
        ];

        impl CommandCode {
            /// The command's static facts.
            pub const fn info(self) -> &'static CommandInfo {
                match self {
                    $( Self::$variant => &CommandInfo {
                        code: CommandCode::$variant, name: $name, origin: Origin::$origin,
                        runs: Runs::$runs, broadcast: $b, replies: $r, moves: $m,
                        repeat: Repeat::$rep,
                    }, )*
                }
            }

            /// One-line description (kept out of [`CommandInfo`] so firmware that only checks
            /// flags does not link the text).
            pub const fn doc(self) -> &'static str {
                match self {
                    $( Self::$variant => $doc, )*
                }
            }

            /// The command with this code, if any.
            pub const fn from_u8(code: u8) -> Option<Self> {
                match code {
                    $( $code => Some(Self::$variant), )*
                    _ => None,
                }
            }
        }
    };
}

commands! {
    0x00 Stop "stop" Host Both bcast=true reply=true moves=false repeat=Harmless
        "Abort any motion or datum at once and hold the rotors (highest priority).";
    0x01 CollisionReport "collision_report" Node Application bcast=false reply=false moves=false repeat=Never
        "Unsolicited: an axis saw sustained over-current and was braked.";
    0x02 FaultReport "fault_report" Node Both bcast=false reply=false moves=false repeat=Never
        "Unsolicited: a fault was raised (over-temperature, datum failure, brown-out, watchdog).";
    0x03 DriveMode "drive_mode" Host Application bcast=true reply=true moves=false repeat=Harmless
        "Set each axis to hold (rotor lock), brake (low sides on) or off (high impedance).";
    0x08 Start "start" Host Application bcast=true reply=true moves=true repeat=Never
        "Start the armed trajectory now (the broadcast alternative to the sync line).";
    0x09 Arm "arm" Host Application bcast=true reply=true moves=true repeat=IfDone
        "Arm a stored trajectory slot to start on the sync-line edge or a start command.";
    0x0A GoToAbsolute "goto_absolute" Host Application bcast=true reply=true moves=true repeat=IfDone
        "Move to absolute joint angles with the speed/acceleration-limited profile.";
    0x0B GoToRelative "goto_relative" Host Application bcast=true reply=true moves=true repeat=Never
        "Move by joint-angle increments (FVC corrections).";
    0x0C Datum "datum" Host Application bcast=true reply=true moves=false repeat=IfDone
        "Find the hard stop of one or both axes by stall detection and set the joint zero.";
    0x0D ClearFault "clear_fault" Host Application bcast=true reply=true moves=false repeat=Harmless
        "Clear latched collision and datum faults.";
    0x10 Status "status" Host Both bcast=true reply=true moves=false repeat=Harmless
        "Read the status bitfield.";
    0x11 GetPosition "get_position" Host Application bcast=true reply=true moves=false repeat=Harmless
        "Read the commanded joint angles.";
    0x12 SetPosition "set_position" Host Application bcast=false reply=true moves=false repeat=Harmless
        "Declare the current joint angles (re-zero without a datum).";
    0x13 SetSpeedLimits "set_speed_limits" Host Application bcast=true reply=true moves=false repeat=Harmless
        "Set per-axis maximum joint speed and acceleration for go-to moves.";
    0x14 SetCurrentLimits "set_current_limits" Host Application bcast=true reply=true moves=false repeat=Harmless
        "Set drive and hold current, collision threshold and persistence (both axes).";
    0x18 TrajectoryBegin "trajectory_begin" Host Application bcast=false reply=true moves=false repeat=Harmless
        "Begin uploading a trajectory into a slot: point counts and start angles.";
    0x19 TrajectoryData "trajectory_data" Host Application bcast=false reply=false moves=false repeat=Never
        "Two waypoints of the upload; the sequence field is the frame index; not answered.";
    0x1A TrajectoryEnd "trajectory_end" Host Application bcast=false reply=true moves=false repeat=Harmless
        "End the upload with its CRC-32; the reply gives the map of frames received.";
    0x1B SelectSlot "select_slot" Host Application bcast=true reply=true moves=false repeat=Harmless
        "Select the stored trajectory slot that the next arm uses.";
    0x20 ConfigRead "config_read" Host Application bcast=false reply=true moves=false repeat=Harmless
        "Read one configuration value.";
    0x21 ConfigWrite "config_write" Host Application bcast=true reply=true moves=false repeat=Harmless
        "Write one configuration value (RAM; persist with config_save).";
    0x22 ConfigSave "config_save" Host Application bcast=true reply=true moves=false repeat=Harmless
        "Save configuration and calibration to flash.";
    0x30 Identify "identify" Host Both bcast=true reply=true moves=false repeat=Harmless
        "Read one page of identity: MCU UID, hardware id, firmware versions, mode.";
    0x31 UidSearch "uid_search" Host Both bcast=false reply=true moves=false repeat=Harmless
        "Unassigned nodes whose UID matches the probed bits answer (LSS-fastscan style).";
    0x32 UidAssign "uid_assign" Host Both bcast=false reply=true moves=false repeat=Never
        "Give the node selected by a complete UID search its node id.";
    0x33 LowPowerEnter "low_power_enter" Host Application bcast=true reply=true moves=false repeat=IfDone
        "Enter the static low-power mode for a science exposure.";
    0x34 LowPowerLeave "low_power_leave" Host Application bcast=true reply=true moves=false repeat=Harmless
        "Leave the low-power mode.";
    0x35 RebootToBootloader "reboot_to_bootloader" Host Both bcast=true reply=true moves=false repeat=Harmless
        "Reboot into (or, in the boot window, stay in) the bootloader.";
    0x40 UpdateBegin "update_begin" Host Bootloader bcast=true reply=true moves=false repeat=Harmless
        "Open a firmware update session: image length and CRC-32.";
    0x41 UpdateQueryMissing "update_query_missing" Host Bootloader bcast=true reply=true moves=false repeat=Harmless
        "Ask a node for its update state and the next range of chunks it lacks.";
    0x42 UpdateEnd "update_end" Host Bootloader bcast=true reply=true moves=false repeat=IfDone
        "Verify the received image (header, CRC-32) and mark it bootable.";
    0x43 BootApplication "boot_application" Host Bootloader bcast=true reply=true moves=false repeat=IfDone
        "Leave the bootloader and start the application if it is valid.";
    0x50 UpdateData "update_data" Host Bootloader bcast=true reply=false moves=false repeat=Never
        "One 8-byte chunk of a firmware image (bulk identifier layout; not answered).";
    0x7E Telemetry "telemetry" Host Application bcast=true reply=true moves=false repeat=Harmless
        "Read axis currents, supply voltage and temperatures (lowest priority).";
}

impl CommandCode {
    /// The command's name.
    pub fn name(self) -> &'static str {
        self.info().name
    }

    /// For a command marked [`Repeat::IfDone`]: whether the refusal `code` with `status`, the
    /// answer to a repeat, shows that an earlier attempt already took effect.
    ///
    /// | command | the state an earlier attempt leaves |
    /// |---|---|
    /// | `arm` | armed (status ARMED; the firmware refuses to arm while a trajectory is armed or running) |
    /// | `goto_absolute` | moving (a robot refuses a go-to while it moves) |
    /// | `datum` | datum running |
    /// | `low_power_enter` | in low-power mode |
    /// | `update_end`, `boot_application` | the application answers (`unknown command`, no BOOTLOADER bit): the node verified its image and booted it |
    pub const fn already_done(self, code: ReplyCode, status: Status) -> bool {
        if code.is_ok() {
            return true;
        }
        match self {
            Self::Arm => status.contains(Status::ARMED),
            Self::GoToAbsolute => {
                status.intersects(Status(Status::MOVING_ALPHA.0 | Status::MOVING_BETA.0))
            }
            Self::Datum => status.contains(Status::DATUM_RUNNING),
            Self::LowPowerEnter => status.contains(Status::LOW_POWER),
            Self::UpdateEnd | Self::BootApplication => {
                matches!(code, ReplyCode::UnknownCommand) && !status.contains(Status::BOOTLOADER)
            }
            _ => false,
        }
    }
}

impl core::fmt::Display for CommandCode {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

use crate::{ReplyCode, Status};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn repeat_rules_match_the_table() {
        let every_bit = Status(u32::MAX);
        for c in COMMANDS {
            let has_rule = c.code.already_done(ReplyCode::WrongState, every_bit)
                || c.code
                    .already_done(ReplyCode::UnknownCommand, Status::EMPTY);
            assert_eq!(has_rule, c.repeat == Repeat::IfDone, "{}", c.name);
            assert!(
                !c.code.already_done(ReplyCode::WrongState, Status::EMPTY),
                "{}: a refusal without a status proves nothing",
                c.name
            );
        }
        for c in [
            CommandCode::GoToRelative,
            CommandCode::Start,
            CommandCode::TrajectoryData,
        ] {
            assert_eq!(c.info().repeat, Repeat::Never, "{c}");
        }
        assert!(CommandCode::Arm.already_done(ReplyCode::WrongState, Status::ARMED));
        assert!(!CommandCode::Arm.already_done(ReplyCode::Faulted, Status::COLLISION_ALPHA));
    }

    #[test]
    fn table_is_complete_and_ordered() {
        for w in COMMANDS.windows(2) {
            assert!(w[0].code < w[1].code, "{} before {}", w[0].name, w[1].name);
        }
        for code in 0..=0x7Fu8 {
            if let Some(c) = CommandCode::from_u8(code) {
                assert_eq!(c as u8, code);
                assert_eq!(c.info().code, c);
            }
        }
    }

    #[test]
    fn safety_messages_win_arbitration() {
        let routine = [
            CommandCode::Telemetry,
            CommandCode::Status,
            CommandCode::UpdateData,
        ];
        for urgent in [CommandCode::Stop, CommandCode::CollisionReport] {
            for r in routine {
                assert!(urgent < r);
            }
        }
        let last = COMMANDS.last().map(|c| c.code);
        assert_eq!(last, Some(CommandCode::Telemetry));
    }
}
