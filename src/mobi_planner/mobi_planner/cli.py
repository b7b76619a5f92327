"""``mobi plan``: a-priori plans from the command line (pure; no rclpy).

* ``mobi plan draft WORLD [--seed N] [--exact] [--out FILE]``: draft a ``mobi_plan/1`` plan from a
  world file (a path, or the name of a shipped world such as ``default_hallway``), blurred like a
  person's sketch (seeded; ``--exact``: no blur); writes YAML to FILE (or stdout) and prints a summary.
* ``mobi plan check FILE``: load and validate a plan; print its summary, or the error (exit 2).
* ``mobi plan route FILE FROM TO``: the route by level. FROM: ``start`` (the plan's start), a place
  name, or ``HALL@AT``; TO: a place name or ``HALL@AT``. ``--closed DOOR`` (repeatable) marks doors
  closed; ``--flat`` uses flat A* instead. Exit 1 when there is no route (the reason is printed).

Exit codes: 0 done, 1 no route, 2 bad input (usage, unreadable or invalid world/plan).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["main"]

EXIT_OK, EXIT_NO_ROUTE, EXIT_ERROR = 0, 1, 2


def _world_path(arg: str) -> Path:
    p = Path(arg)
    if p.is_file() or p.suffix:
        return p
    from mobi_sim.world import default_world_path

    return default_world_path().parent / f"{arg}.yaml"


def _place(text: str):
    if "@" in text:
        hall, _, at = text.rpartition("@")
        try:
            return (hall, float(at))
        except ValueError:
            raise argparse.ArgumentTypeError(f"HALL@AT needs a number after @, got {text!r}") from None
    return text


def cmd_draft(a) -> int:
    from mobi_sim.world import WorldError

    from .draft import Blur, draft_plan_with_notes
    from .plan import PlanError, dump_plan

    path = _world_path(a.world)
    try:
        plan, notes = draft_plan_with_notes(str(path), seed=a.seed,
                                            blur=Blur.none() if a.exact else Blur())
    except (WorldError, PlanError) as e:
        print(f"mobi plan draft: {e}", file=sys.stderr)
        return EXIT_ERROR
    how = "exact geometry (no blur)" if a.exact else f"blurred like a sketch, seed {a.seed}"
    header = [f"mobi_plan/1 drafted by 'mobi plan draft' from world {plan.name!r} ({path.name}), {how}.",
              "What a person would know: halls, junctions, door order and sides, nominal sizes.",
              "Door states are unknown in drafts. Format: docs/plan.md."]
    header += [f"note: {n}" for n in notes]
    text = dump_plan(plan, "\n".join(header))
    if a.out:
        out = Path(a.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
        print(f"wrote {out}")
    else:
        sys.stdout.write(text)
    stream = sys.stdout if a.out else sys.stderr
    print(plan.summary(), file=stream)
    for n in notes:
        print(f"  note: {n}", file=stream)
    return EXIT_OK


def cmd_check(a) -> int:
    from .plan import PlanError, load_plan

    try:
        plan = load_plan(a.file)
    except PlanError as e:
        print(f"mobi plan check: {e}", file=sys.stderr)
        return EXIT_ERROR
    print(f"{a.file}: ok")
    print(plan.summary())
    return EXIT_OK


def cmd_route(a) -> int:
    from .plan import PlanError, load_plan
    from .route import NoRoute, flat_astar, plan_route

    try:
        plan = load_plan(a.file)
    except PlanError as e:
        print(f"mobi plan route: {e}", file=sys.stderr)
        return EXIT_ERROR
    search = flat_astar if a.flat else plan_route
    try:
        r = search(plan, a.start, a.goal, frozenset(a.closed or ()))
    except NoRoute as e:
        print(f"mobi plan route: no route: {e.reason}", file=sys.stderr)
        return EXIT_NO_ROUTE
    print(r.describe())
    return EXIT_OK


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mobi plan", description="A-priori plans (mobi_plan/1): draft "
                                "from a world file, check, show routes. See docs/plan.md.")
    sub = p.add_subparsers(dest="cmd", metavar="COMMAND", required=True)
    d = sub.add_parser("draft", help="draft a plan from a world file")
    d.add_argument("world", help="world file, or a shipped world's name (default_hallway)")
    d.add_argument("--seed", type=int, default=0, help="blur seed (default 0)")
    d.add_argument("--exact", action="store_true", help="no blur: the world's exact geometry")
    d.add_argument("--out", help="write the plan here (default: stdout)")
    d.set_defaults(func=cmd_draft)
    c = sub.add_parser("check", help="load and validate a plan file")
    c.add_argument("file")
    c.set_defaults(func=cmd_check)
    r = sub.add_parser("route", help="the route between two places, by level")
    r.add_argument("file")
    r.add_argument("start", type=_place, help="'start', a place name, or HALL@AT")
    r.add_argument("goal", type=_place, help="a place name or HALL@AT")
    r.add_argument("--closed", action="append", metavar="DOOR", help="a door known closed (repeatable)")
    r.add_argument("--flat", action="store_true", help="flat A* over every door instead")
    r.set_defaults(func=cmd_route)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        a = parser().parse_args(argv)
    except SystemExit as e:
        return int(e.code or 0) if e.code in (0, None) else EXIT_ERROR
    return a.func(a)


if __name__ == "__main__":
    sys.exit(main())
