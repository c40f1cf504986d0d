"""The `plas-batched` command: several runs that differ only in seed, max latent action or epsilon, trained in
one process as one batched model (`plas.train.batched`); member k's run directory is OUT/<k>. Exit code 3
when a member diverged.

    plas-batched --members policy.max_latent_action=0.5,1,2,3 --out outputs/batched/fig6 dataset=hopper-medium
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from plas.cli import DIVERGED_EXIT, fail
from plas.common import unwritable
from plas.config import VARYING, SettingError, check_overrides
from plas.train import interrupt
from plas.train.interrupt import Interrupted


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="plas-batched", description=__doc__.splitlines()[0])
    parser.add_argument("--members", action="append", required=True, metavar="KEY=V1,V2,...",
                        help=f"the setting(s) the members differ in: {', '.join(VARYING)} (repeat to zip "
                             "several)")
    parser.add_argument("--out", required=True, help="directory; member k's run directory is OUT/<k>")
    parser.add_argument("overrides", nargs="*", help="Hydra overrides shared by every member")
    args = parser.parse_args(argv)
    try:  # the schema's checks first (unknown keys with the key that was meant, types, ranges); a malformed
        # --members item is member_overrides' to refuse
        check_overrides(args.overrides)
        check_overrides([m for m in args.members if "=" in m], each_value_a_run=True)
    except SettingError as e:
        fail("plas-batched", str(e))
    # the training machinery (torch), once the settings are checked: a refusal answers without it
    from plas.train.batched import compose_members, run_batched
    from plas.train.completion import completed
    from plas.train.outcome import ending
    from plas.train.prepare import typed

    try:
        cfgs, members = compose_members(args.overrides, args.members)
    except SystemExit as e:  # our one-line refusals carry their message; exit 2 like `plas`
        if isinstance(e.code, str):
            print(e.code, file=sys.stderr)
            sys.exit(2)
        raise
    except SettingError as e:
        fail("plas-batched", str(e))
    out = Path(args.out)
    if problem := unwritable(out):  # before anything is trained (a file there, a read-only place)
        fail("plas-batched", f"--out {out}: cannot be written ({problem})")
    dirs = [out / str(k) for k in range(len(cfgs))]
    try:
        with interrupt.handling():
            # like `plas` and the sweeps: rerunning the command trains only what is not done
            done = {k: s for k, (c, d) in enumerate(zip(cfgs, dirs, strict=True))
                    if (s := completed(d, typed(c), say=True)) is not None}
            for k in done:
                print(f"[plas] {dirs[k]} already completed; skipping (delete its summary.json to run it "
                      "again)", flush=True)
            todo = [k for k in range(len(cfgs)) if k not in done]
            trained = run_batched([cfgs[k] for k in todo], [dirs[k] for k in todo],
                                  [args.overrides + members[k] for k in todo]) if todo else []
    except Interrupted as e:  # the members not completed are trained again by the same command
        command = ["plas-batched", *(sys.argv[1:] if argv is None else argv)]
        interrupt.say_and_exit(interrupt.resume_line("plas-batched", command, e), e)
    except Exception as e:
        how = ending(e)  # bad input or a storage problem (a full disk, a CVAE lock held too long): one line
        if how.refusal is None:
            raise
        fail("plas-batched", how.refusal)
    summaries = [done[k] if k in done else trained[todo.index(k)] for k in range(len(cfgs))]
    for d, m, s in zip(dirs, members, summaries, strict=True):
        score = s.get("final_normalized_score")
        print(f"[plas] {' '.join(m)}: {s['status']}, final return {s['final_return']}, normalized score "
              f"{score if score is None else round(score, 2)}; results in {d}", flush=True)
    if any(s["status"] == "diverged" for s in summaries):
        sys.exit(DIVERGED_EXIT)


if __name__ == "__main__":
    main()
