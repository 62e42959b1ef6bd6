"""`cops-actor --env MODULE:NAME --run-id ID --actor-id N` (or `python -m cops_actor ...`):
serves the environment ``MODULE.NAME()`` (or, with ``--vec-env MODULE:NAME``, the vectorised
env ``MODULE.NAME(copies)``, :mod:`cops_actor.vec_env`) as one actor of a run (what `launcher --actor-cmd`
starts, with a wrapper script that names the env; the launcher adds `--run-id`, `--actor-id`
and `--config`). ``MODULE`` is imported from the working directory too, as with ``-m``."""

import argparse
import importlib
import os
import sys

from .serve import ServeError, serve


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="cops-actor", description=__doc__)
    which = parser.add_mutually_exclusive_group(required=True)
    which.add_argument("--env", help="MODULE:NAME of an Env class or factory")
    which.add_argument("--vec-env", help="MODULE:NAME of a vectorised env's class or factory, "
                                         "called with the number of copies")
    parser.add_argument("--run-id", required=True)
    parser.add_argument("--actor-id", type=int, required=True)
    parser.add_argument("--config", help="the run's config (accepted; the learner owns it)")
    parser.add_argument("--learner-wait-s", type=float, default=600.0)
    args = parser.parse_args(argv)
    flag, target = ("--vec-env", args.vec_env) if args.vec_env else ("--env", args.env)
    module, _, name = target.partition(":")
    # The console script, unlike `python -m`, does not put the working directory on the path.
    if os.getcwd() not in sys.path:
        sys.path.insert(0, os.getcwd())
    try:
        env = getattr(importlib.import_module(module), name or "Env")
        if not args.vec_env:
            env = env()
    except (ImportError, AttributeError) as e:
        print(f"error: {flag} {target}: {e}", file=sys.stderr)
        return 2
    try:
        report = serve(env, args.run_id, args.actor_id, learner_wait=args.learner_wait_s,
                       vectorised=bool(args.vec_env))
    except ServeError as e:
        print(f"error: actor {args.actor_id}: {e}", file=sys.stderr)
        return 130 if "signal" in str(e) else 1
    print(f"actor {args.actor_id} of run {args.run_id}: {report.slots} slots, "
          f"{report.steps} steps", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
