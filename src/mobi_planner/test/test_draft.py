"""mobi_planner.draft and the ``mobi plan`` CLI: drafts of every world load; exact geometry; blur."""
import glob
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from mobi_planner import cli
from mobi_planner.draft import PSEUDO_HALL, Blur, draft_plan, draft_plan_with_notes, min_area_rect
from mobi_planner.plan import load_plan, parse_plan, plan_to_dict, plans_dir
from mobi_sim.world import default_world_path, load_world

WORLDS = sorted(glob.glob(str(default_world_path().parent / "*.yaml")))


def test_four_worlds_shipped():
    assert {Path(w).stem for w in WORLDS} >= {"default_hallway", "box_room", "room_posts", "t_junction"}


@pytest.mark.parametrize("world", WORLDS, ids=[Path(w).stem for w in WORLDS])
@pytest.mark.parametrize("exact", [True, False])
def test_drafts_of_every_world_validate(world, exact, tmp_path):
    p = draft_plan(world, seed=3, blur=Blur.none() if exact else Blur())
    again = parse_plan(plan_to_dict(p), "again")
    assert plan_to_dict(again) == plan_to_dict(p)
    assert all(d.state == "unknown" for d in p.doors.values())
    w = load_world(world)
    # every drafted door leads where the world says
    for d in w.doors:
        if d["id"] in p.doors:
            assert p.doors[d["id"]].leads_to == d["leads_to"]


@pytest.mark.parametrize("world", WORLDS, ids=[Path(w).stem for w in WORLDS])
def test_shipped_plans_are_seed_1_drafts(world):
    shipped = load_plan(plans_dir() / f"{Path(world).stem}.yaml")
    assert plan_to_dict(shipped) == plan_to_dict(draft_plan(world, seed=1))


def test_exact_default_world():
    p = draft_plan(default_world_path(), blur=Blur.none())
    d = p.doors["door_105"]
    assert d.hall == "corridor_1" and d.side == "left" and d.order == 5
    assert d.at == pytest.approx(12.0, abs=1e-9)
    assert p.doors["door_106"].side == "right"
    assert p.doors["door_201"].hall == "corridor_2"
    assert p.doors["door_201"].side == "right"
    assert p.doors["door_201"].at == pytest.approx(5.0, abs=1e-9)   # corridor_2 starts at y = -1
    h1 = p.halls["corridor_1"]
    assert h1.length == pytest.approx(20.0) and h1.width == pytest.approx(2.0)
    assert h1.heading == pytest.approx(0.0, abs=1e-12)      # runs away from the start (x = 1)
    assert p.halls["corridor_2"].heading == pytest.approx(math.pi / 2, abs=1e-12)
    (j,) = p.junctions.values()
    assert j.at_on("corridor_1") == pytest.approx(20.0, abs=1e-3)
    assert j.at_on("corridor_2") == pytest.approx(1.0, abs=1e-3)
    assert p.start.hall == "corridor_1"
    np.testing.assert_allclose(p.start.pose, [1.0, 0.0, 0.0], atol=1e-12)
    r = p.rooms["office_105"]
    assert r.doors == ("door_105",)
    assert r.size == pytest.approx((4.0, 4.0)) and r.goal_depth == pytest.approx(1.2)


def test_exact_t_junction_branch_runs_away_from_the_junction():
    p = draft_plan(default_world_path().parent / "t_junction.yaml", blur=Blur.none())
    j = p.junctions["j_main_hall_branch"]
    assert j.at_on("main_hall") == pytest.approx(7.0, abs=1e-3)
    assert j.at_on("branch") == pytest.approx(0.0, abs=1e-3)
    assert p.doors["door_w1"].hall == "branch" and p.doors["door_w1"].side == "left"
    assert p.doors["door_e1"].side == "right"


def test_blur_reproducible_and_seed_dependent():
    a, b, c = (plan_to_dict(draft_plan(default_world_path(), seed=s)) for s in (7, 7, 8))
    assert a == b
    assert a != c
    exact = draft_plan(default_world_path(), blur=Blur.none())
    blurred = draft_plan(default_world_path(), seed=7)
    dat = [blurred.doors[i].at - exact.doors[i].at for i in exact.doors]
    assert 0 < np.std(dat) < 0.5
    assert all(blurred.doors[i].width == exact.doors[i].width for i in exact.doors)   # nominal


def test_world_without_halls_gets_a_pseudo_hall():
    p, notes = draft_plan_with_notes(default_world_path().parent / "box_room.yaml", blur=Blur.none())
    assert list(p.halls) == [PSEUDO_HALL]
    assert p.halls[PSEUDO_HALL].length == pytest.approx(6.0)
    assert p.halls[PSEUDO_HALL].width == pytest.approx(4.0)
    assert set(p.rooms["room"].doors) == {"door_n", "door_e"}
    assert any("no halls" in n for n in notes)


def _l_world(tmp_path) -> Path:
    w = yaml.safe_load(default_world_path().read_text())
    # one L-shaped hall instead of the two corridors
    w["halls"] = [{"id": "ell", "polygon": [[0, -1], [22, -1], [22, 12], [20, 12], [20, 1], [0, 1]]}]
    w["building"]["floors"][0]["halls"] = ["ell"]
    f = tmp_path / "ell.yaml"
    f.write_text(yaml.safe_dump(w))
    return f


def test_l_shaped_hall_drafts_with_a_note(tmp_path):
    p, notes = draft_plan_with_notes(_l_world(tmp_path), seed=0)
    assert list(p.halls) == ["ell"]
    assert len(p.doors) == 10
    assert any("not rectangular" in n for n in notes)


def test_min_area_rect_of_a_rotated_rectangle():
    th = 0.3
    u, v = np.array([math.cos(th), math.sin(th)]), np.array([-math.sin(th), math.cos(th)])
    pts = np.array([s * 5 * u + t * 1 * v for s, t in ((-1, -1), (1, -1), (1, 1), (-1, 1))]) + [3, 4]
    c, uu, L, W = min_area_rect(pts)
    np.testing.assert_allclose(c, [3, 4], atol=1e-9)
    assert abs(float(uu @ u)) == pytest.approx(1.0, abs=1e-12)
    assert (L, W) == (pytest.approx(10.0), pytest.approx(2.0))


# --- CLI, in process

def test_cli_draft_and_check(tmp_path, capsys):
    out = tmp_path / "p.yaml"
    assert cli.main(["draft", str(default_world_path()), "--seed", "2", "--out", str(out)]) == 0
    text = out.read_text()
    assert text.startswith("# mobi_plan/1 drafted by 'mobi plan draft' from world 'default_hallway'")
    assert "seed 2" in text.splitlines()[0]
    assert plan_to_dict(load_plan(out)) == plan_to_dict(draft_plan(default_world_path(), seed=2))
    capsys.readouterr()
    assert cli.main(["check", str(out)]) == 0
    assert "10 doors, 10 rooms" in capsys.readouterr().out
    assert cli.main(["draft", "t_junction", "--exact", "--out", str(tmp_path / "t.yaml")]) == 0
    assert load_plan(tmp_path / "t.yaml").doors["door_s1"].at == pytest.approx(3.0, abs=1e-9)


def test_cli_check_error_exit_2(tmp_path, capsys):
    f = tmp_path / "bad.yaml"
    d = plan_to_dict(draft_plan(default_world_path()))
    d["doors"][0]["hall"] = "corridor_9"
    f.write_text(yaml.safe_dump(d))
    assert cli.main(["check", str(f)]) == 2
    assert f"{f}: doors[0].hall: unknown hall 'corridor_9'" in capsys.readouterr().err
    assert cli.main(["draft", str(tmp_path / "missing.yaml")]) == 2


def test_cli_route(capsys):
    f = str(plans_dir() / "default_hallway.yaml")
    assert cli.main(["route", f, "start", "office_201"]) == 0
    out = capsys.readouterr().out
    assert "corridor_1 -> corridor_2" in out and "door_201" in out
    assert cli.main(["route", f, "start", "ofice_201"]) == 1
    assert "office_201" in capsys.readouterr().err
    assert cli.main(["route", f, "corridor_2@3.0", "office_105", "--flat"]) == 0
    assert cli.main(["bogus"]) == 2
