"""A wall the user can push against, printing the estimated push force.

Run a device and the daemon (its app endpoint is on by default), then this app::

    haptics sim --start-hub --scenario 1 --truth &     # an emulated device: S1's hand pushes ±0.4 N on z
    haptics daemon &                                    # the loop; apps at ws://127.0.0.1:29537/ws
    python examples/app_wall.py                         # a floor at z = 120 mm, normal +z

While the handle presses into the wall the brakes push back (F_rendered along the normal) and
the sensorless estimate F̂ says how hard the user pushes; with the emulator's TRUTH frames the
true force is printed beside it. Ctrl-C (or --seconds) ends it and releases the brakes.
"""

from __future__ import annotations

import argparse

from driver.app import connect


def fmt(v) -> str:
    return "   –  " if v is None or v[0] is None else f"{v[0]:+6.2f} {v[1]:+6.2f} {v[2]:+6.2f}"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=29537)
    p.add_argument("--token", default=None)
    p.add_argument("--z", type=float, default=0.120, help="the wall's height [m] (default 0.120)")
    p.add_argument("--seconds", type=float, default=None, help="stop after S seconds of device time")
    args = p.parse_args()
    with connect(args.host, args.port, args.token) as dev:
        print(f"connected: {dev.hello['device']['estimator']['kind']} estimator, "
              f"force limit {dev.hello['device']['force_limit']:.1f} N")
        dev.set_scene({"type": "wall", "point": [0.0, 0.0, args.z], "normal": [0.0, 0.0, 1.0]})
        print("      t [s]   z [mm] | F_hat (estimate) [N]  | F_true [N]            | F_rendered [N]")
        t0 = None
        try:
            for s in dev.states(10):
                t0 = s.t if t0 is None else t0
                depth = args.z - s.x[2]
                push = -s.F_hat[2] if depth >= 0 else 0.0  # the push into the wall, as estimated
                print(f"{s.t:10.2f} {s.x[2] * 1000:8.2f} | {fmt(s.F_hat)} | {fmt(s['F_true'])} | "
                      f"{fmt(s.F_rendered)}" + (f"   pushing {max(push, 0.0):.2f} N" if depth >= 0 else ""))
                if args.seconds is not None and s.t - t0 >= args.seconds:
                    break
        except KeyboardInterrupt:
            pass
        finally:
            dev.release()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
