"""`vlp-rig config`: print an example rig.toml, or check one and show what it resolves to."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("config", help="print an example rig.toml or check one")
    action = p.add_subparsers(dest="action", required=True)
    action.add_parser("example", help="every key with its default, unit and bounds").set_defaults(func=_example)
    check = action.add_parser("check", help="validate a rig.toml and the room and camera files it names")
    check.add_argument("file")
    check.set_defaults(func=_check)


def _example(args) -> int:
    from rig import config as rigconfig

    print(rigconfig.example_toml())
    return 0


def _check(args) -> int:
    from rig import config as rigconfig

    cfg = rigconfig.load(args.file)
    rigconfig.check_host(cfg)
    room, camera = rigconfig.load_room_and_camera(cfg)
    print(f"{args.file}: ok; room {room.source} ({len(room.leds)} LEDs), camera {camera.source} "
          f"({camera.width}x{camera.height}, row time {camera.row_time_us} µs, exposure {camera.exposure_us} µs)")
    print(rigconfig.positioning_summary(cfg))
    return 0
