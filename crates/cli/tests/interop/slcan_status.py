"""Drives `tessera slcan serve` with python-can's slcan interface and cantools.

Usage: python3 slcan_status.py DEVICE DBC

Encodes a status request for node m0.b0.p0 from Tessera's own DBC with cantools, sends it
through python-can's `slcan` interface, waits for the node's reply, decodes it with the same
DBC and checks it. Prints the decoded reply; exits non-zero on any mismatch.
"""

import sys
import time

import can
import cantools


def main() -> int:
    device, dbc_path = sys.argv[1], sys.argv[2]
    db = cantools.database.load_file(dbc_path, strict=True)
    request = db.get_message_by_name("status_req")
    reply = db.get_message_by_name("status_rep")
    bus = can.Bus(interface="slcan", channel=device, bitrate=1_000_000)
    try:
        data = request.encode({})
        bus.send(can.Message(arbitration_id=request.frame_id, data=data, is_extended_id=True))
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            msg = bus.recv(timeout=0.5)
            if msg is None or msg.arbitration_id != reply.frame_id:
                continue
            decoded = reply.decode(msg.data)
            print(f"status_rep {msg.arbitration_id:08X}: {decoded}")
            problems = []
            if not 0 <= decoded["temperature"] <= 80:
                problems.append(f"temperature {decoded['temperature']} degC")
            if decoded["NODE_ID_ASSIGNED"] != 1:
                problems.append("NODE_ID_ASSIGNED is not set")
            if decoded["reserved_flags"] != 0:
                problems.append(f"reserved_flags {decoded['reserved_flags']}")
            if str(decoded["last_fault"]) not in ("none", "0"):
                problems.append(f"last_fault {decoded['last_fault']}")
            if problems:
                print("unexpected:", ", ".join(problems))
                return 1
            return 0
        print(f"no status_rep ({reply.frame_id:08X}) within 10 s")
        return 1
    finally:
        bus.shutdown()


if __name__ == "__main__":
    sys.exit(main())
