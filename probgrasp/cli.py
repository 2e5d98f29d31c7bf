"""The ``probgrasp`` command line."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from probgrasp.sim.objects import OBJECTS


def _grasp(args) -> int:
    from probgrasp.pose import Grasp, Pose2D
    from probgrasp.sim import hand
    from probgrasp.sim.world import GraspWorld

    grasp = Grasp(args.x, args.y, args.psi, approach=args.approach, spread=args.spread)
    pose = Pose2D(args.object_x, args.object_y, args.object_theta)
    with GraspWorld(args.object, seed=args.seed) as world:
        result = world.execute(grasp, pose)
    print(f"{args.object} at (x={args.object_x:+.3f} m, y={args.object_y:+.3f} m, theta={math.degrees(args.object_theta):+.1f} deg); "
          f"{args.approach} grasp at (x={args.x:+.3f}, y={args.y:+.3f}) approaching along psi={math.degrees(args.psi):+.1f} deg")
    print("joint angles (deg):  " + "  ".join(f"{n}={math.degrees(a):6.1f}" for n, a in zip(hand.FLEX_JOINTS, result.joint_angles)))
    print("pads touching:       " + (", ".join(n for n, t in zip(hand.PAD_LINKS, result.pad_contacts) if t) or "none"))
    print(f"contact points:      {len(result.contacts['points'])} (total normal force {sum(result.contacts['forces']):.1f} N)")
    print(f"epsilon:             {result.epsilon:.4f}")
    print(f"stable (shake test): {result.stable}")
    print("object after:        ({:+.3f}, {:+.3f}, {:+.1f} deg)".format(*result.object_pose_after[:2], math.degrees(result.object_pose_after[2])))
    if args.out:
        from probgrasp.io import write_json

        print(f"wrote {write_json(args.out / 'grasp.json', result.to_dict())}")
    return 0


def _demo(args) -> int:
    from tqdm.auto import tqdm

    from probgrasp.episode import run_episode
    from probgrasp.priors import get_prior

    args.out.mkdir(parents=True, exist_ok=True)
    recording = args.out / "episode.rrd"
    print(f"probgrasp demo: the {args.object}, {args.uncertainty} uncertainty, {args.method} planner, seed {args.seed}")
    header = f"{'attempt':>7}  {'mode':7}  {'E[stable]':>9}  {'E[H]':>6}  {'stable':>6}  {'epsilon':>7}  {'H(w)':>6}  {'H(kNN)':>7}  {'ESS':>6}  {'pos err':>8}  {'ang err':>7}"
    lines = []
    bar = tqdm(total=args.attempts, desc="attempts", unit="attempt", leave=False)

    def report(t, a):
        lines.append(f"{t + 1:7d}  {a.mode:7}  {a.expected_stability:9.3f}  {a.expected_entropy:6.2f}  {str(a.stable):>6}  {a.epsilon:7.3f}  "
                     f"{a.belief['entropy']:6.2f}  {a.belief['differential_entropy']:7.2f}  {a.belief['ess']:6.0f}  {1000 * a.pose_error['position']:6.1f}mm  "
                     f"{math.degrees(a.pose_error['angle']):5.1f}deg")
        bar.update()

    episode = run_episode(get_prior(args.uncertainty), args.object, args.method, attempts=args.attempts, seed=args.seed,
                          recording=recording, num_particles=args.particles, progress=report)
    bar.close()
    print(header)
    print("\n".join(lines))
    outcome = f"held on attempt {episode.attempts_used}" if episode.success else f"no grasp held in {episode.attempts_used} attempts"
    print(f"true pose ({episode.true_pose[0]:+.3f}, {episode.true_pose[1]:+.3f}, {math.degrees(episode.true_pose[2]):+.1f} deg): {outcome}")
    path = episode.save(args.out / "episode.json")
    print(f"wrote {path} and {recording} (open it with `probgrasp view {recording}`)")
    return 0


def _view(args) -> int:
    from probgrasp.record import view

    return view(args.file)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="probgrasp", description="Sensor-based grasp planning under object-pose uncertainty.")
    commands = parser.add_subparsers(dest="command", required=True)

    def add_grasp_arguments(p):
        p.add_argument("--object", default="box", choices=sorted(OBJECTS))
        p.add_argument("--object-x", type=float, default=0.0, help="object pose on the table (m)")
        p.add_argument("--object-y", type=float, default=0.01)
        p.add_argument("--object-theta", type=float, default=0.0, help="radians")
        p.add_argument("--x", type=float, default=0.0, help="grasp point (m)")
        p.add_argument("--y", type=float, default=0.0)
        p.add_argument("--psi", type=float, default=0.0, help="approach direction (radians)")
        p.add_argument("--approach", default="side", choices=["side", "top"])
        p.add_argument("--spread", type=float, default=0.0)
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--out", type=Path, default=Path("logs/grasp"))
        p.set_defaults(func=_grasp)

    add_grasp_arguments(commands.add_parser("grasp", help="simulate one grasp and print its sensor readings"))
    from probgrasp.planning.planners import PLANNERS

    demo = commands.add_parser("demo", help="one sequential-grasping episode on the shipped models")
    demo.add_argument("--object", default="mug", choices=sorted(OBJECTS))
    demo.add_argument("--method", default="informative", choices=list(PLANNERS))
    demo.add_argument("--uncertainty", default="large", choices=["small", "large"])
    demo.add_argument("--attempts", type=int, default=5)
    demo.add_argument("--particles", type=int, default=1000)
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--out", type=Path, default=Path("logs/demo"))
    demo.set_defaults(func=_demo)
    view = commands.add_parser("view", help="open a recording (.rrd) in the rerun viewer")
    view.add_argument("file", type=Path)
    view.set_defaults(func=_view)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
