"""Decodes a candump -L log with cantools and a Tessera DBC, by exact identifier.

Usage: python3 dbc_decode.py DBC LOG

Loads the DBC strictly and, for each line, looks the identifier up exactly (no mask). Prints
one JSON object per line: {"line": n, "id": id, "name": message name or null, "signals":
{...} or null, "error": text or null}. Enum signals are printed as their numbers.
"""

import json
import sys

import cantools


def main() -> int:
    db = cantools.database.load_file(sys.argv[1], strict=True)
    with open(sys.argv[2], "rb") as log:
        for n, raw in enumerate(log, start=1):
            fields = raw.split()
            if len(fields) < 3:
                continue
            ident, _, data = fields[2].decode("ascii").partition("#")
            frame_id, payload = int(ident, 16), bytes.fromhex(data)
            out = {"line": n, "id": frame_id, "name": None, "signals": None, "error": None}
            try:
                msg = db.get_message_by_frame_id(frame_id)
            except KeyError:
                print(json.dumps(out))
                continue
            out["name"] = msg.name
            try:
                decoded = msg.decode(payload, decode_choices=False)
                out["signals"] = {k: (v if isinstance(v, int) else float(v)) for k, v in decoded.items()}
            except Exception as e:  # every failure is reported to the Rust test, which fails
                out["error"] = f"{type(e).__name__}: {e}"
            print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
