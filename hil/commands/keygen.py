"""`hil keygen`: a new random SecOC key (drivers/secoc.py)."""
from __future__ import annotations


def add_parser(sub) -> None:
    p = sub.add_parser("keygen", help="write a new random SecOC key (16 bytes, mode 0600) for bus.secoc.key_file")
    p.add_argument("--out", required=True, metavar="KEYFILE")
    p.add_argument("--force", action="store_true", help="replace an existing key file")
    p.set_defaults(func=run, needs_kernels=False)


def run(args) -> int:
    from psfb_hil.drivers.secoc import write_key
    p = write_key(args.out, force=args.force)
    print(f"wrote a new AES-128 SecOC key to {p} (mode 0600); name it in bus.secoc.key_file of both "
          f"nodes' configs, never commit it")
    return 0
