"""``demcal calibrate`` (being written)."""

import argparse


def add_calibrate_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default="quick")
    p.add_argument("--target", type=float, default=39.59)


def calibrate_main(args: argparse.Namespace) -> int:
    raise SystemExit("not yet")
