"""Step rate of the batched vector env against Gymnasium's SyncVectorEnv of the same members.

Both sides are ``gymnasium.make_vec`` of one registered id (default
``magman/NaturalOscillation-v0``, 20 s episodes, so no member ends inside the
timed steps), reset with the same seed (member i seeded ``seed + i``) and
stepped with the same pre-drawn random actions:

* ours: the default ``make_vec`` (:class:`magman.envs.vector.BatchedPlatformVectorEnv`)
  with ``--num-envs`` members, every ``step`` one compiled call on all cores;
* peer: ``vectorization_mode="sync"`` (Gymnasium's SyncVectorEnv of
  ``PlatformEnv``, one env per member, each the compiled tick with N = 1: the
  one-env-per-process way every Gymnasium env is vectorised) with the first
  ``--sync-envs`` members (fewer, default 50: it costs the same per
  member-step whatever N).

Ours is timed again on one numba thread (``batched_one_thread_steps_per_s``):
on a loaded 2-core machine the parallel step waits at its barrier for the
busier core, and the pair of figures shows how much.

Each side is timed over ``--steps`` calls of ``step`` (observations, rewards,
flags and infos included) after a few untimed steps that load the compiled
kernels; the rate is member-steps (control ticks of one member, 1/270 s of
simulated time each) per wall second.  The check ``identical_members``
counts the sync members whose final observation equals the batched member's
bit for bit (all of them is the expected outcome).

    python benchmarks/vector_env.py [--num-envs 1000] [--sync-envs 50] [--steps 270] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        epilog="example: python benchmarks/vector_env.py --num-envs 1000 --steps 270 --json")
    ap.add_argument("--num-envs", type=int, default=1000, help="batched members (default 1000)")
    ap.add_argument("--sync-envs", type=int, default=50,
                    help="members of the SyncVectorEnv peer (default 50)")
    ap.add_argument("--steps", type=int, default=270, help="timed steps (default 270 = 1 s)")
    ap.add_argument("--env-id", default="magman/NaturalOscillation-v0", help="registered id")
    ap.add_argument("--action", default="force", choices=("force", "activation"))
    ap.add_argument("--seed", type=int, default=0, help="reset seed (member i: seed + i)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    if args.num_envs < 1 or args.sync_envs < 1 or args.steps < 1:
        print("error: --num-envs, --sync-envs and --steps must be >= 1", file=sys.stderr)
        sys.exit(2)
    import gymnasium as gym
    import numba

    import magman.envs
    from magman._version import __version__
    from magman.envs.vector import BatchedPlatformVectorEnv

    if args.env_id not in magman.envs.ENV_IDS:
        print(f"error: --env-id must be one of {sorted(magman.envs.ENV_IDS)}, "
              f"got {args.env_id!r}", file=sys.stderr)
        sys.exit(2)
    n_sync = min(args.sync_envs, args.num_envs)
    warm = 10
    ours = gym.make_vec(args.env_id, num_envs=args.num_envs, action=args.action)
    assert isinstance(ours, BatchedPlatformVectorEnv)
    peer = gym.make_vec(args.env_id, num_envs=n_sync, action=args.action,
                        vectorization_mode="sync")
    space = ours.action_space
    space.seed(args.seed)
    acts = np.stack([space.sample() for _ in range(warm + args.steps)])

    def run(env, n):
        env.reset(seed=args.seed)
        for k in range(warm):
            env.step(acts[k, :n])
        t0 = time.perf_counter()
        for k in range(warm, warm + args.steps):
            obs, *_ = env.step(acts[k, :n])
        return time.perf_counter() - t0, obs

    wall_b, obs_b = run(ours, args.num_envs)
    wall_s, obs_s = run(peer, n_sync)
    threads = numba.get_num_threads()
    numba.set_num_threads(1)  # the same kernel on one core (what each core contributes)
    wall_1, _ = run(ours, args.num_envs)
    numba.set_num_threads(threads)
    rate_b = args.num_envs * args.steps / wall_b
    rate_s = n_sync * args.steps / wall_s
    identical = int(sum(np.array_equal(obs_b[i], obs_s[i]) for i in range(n_sync)))
    out = {
        "scenario": ours.scenario.name, "seed": args.seed, "model": ours.scenario.model,
        "version": __version__, "env_id": args.env_id, "action": args.action,
        "num_envs": args.num_envs, "sync_envs": n_sync, "steps": args.steps,
        "batched_wall_s": wall_b, "sync_wall_s": wall_s,
        "batched_steps_per_s": rate_b, "sync_steps_per_s": rate_s,
        "speedup": rate_b / rate_s,
        "batched_one_thread_steps_per_s": args.num_envs * args.steps / wall_1,
        "batched_simulated_s_per_wall_s": rate_b * ours.dt,
        "identical_members": identical, "threads": threads,
        "measures": "member-steps (one member's control tick, 1/270 s) per wall second "
                    "of vector-env step() calls",
    }
    if args.json:
        print(json.dumps(out))
        return
    print(f"{args.env_id} ({args.action}), {args.steps} steps, {out['threads']} threads")
    print(f"  ours  batched, {args.num_envs:5d} members  {rate_b:10.0f} member-steps/s "
          f"({wall_b / args.steps * 1e3:.2f} ms per step)")
    print(f"        batched on 1 thread    {out['batched_one_thread_steps_per_s']:10.0f} "
          f"member-steps/s")
    print(f"  peer  SyncVectorEnv, {n_sync:3d} members  {rate_s:10.0f} member-steps/s "
          f"({wall_s / args.steps * 1e3:.2f} ms per step)")
    print(f"  speedup {rate_b / rate_s:.1f}x; {identical}/{n_sync} sync members "
          f"bit-identical to theirs")


if __name__ == "__main__":
    main()
