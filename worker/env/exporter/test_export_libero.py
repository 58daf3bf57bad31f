"""Unit tests of the exporter's task selection (run by `make test`; no LIBERO import needed)."""
import pytest

from export_libero import SUITE_SIZES, TEST_TASKS, wanted_tasks


def test_items_mix_suites_tasks_and_test_set_in_order_each_once():
    got = wanted_tasks(["libero_10/9", "libero_goal", "test", " libero_10/9 ", ""])
    goal = [f"libero_goal/{i}" for i in range(10)]
    rest = [t for t in TEST_TASKS if t not in goal and t != "libero_10/9"]
    assert got == ["libero_10/9"] + goal + rest


def test_all_is_the_four_suites_and_libero_90_only_on_request():
    assert len(wanted_tasks(["all"])) == 40
    assert len(wanted_tasks(["all"], with_libero_90=True)) == 40 + SUITE_SIZES["libero_90"]


def test_spec_contributes_its_suites_times_tasks():
    spec = 'name = "d"\nsuites = ["libero_spatial", "libero_object"]\ntasks = [0, 2]\nepisodes = 1\n'
    assert wanted_tasks([], spec) == ["libero_spatial/0", "libero_spatial/2", "libero_object/0", "libero_object/2"]
    every = 'name = "d"\nsuites = ["libero_goal"]\ntasks = "all"\n'
    assert wanted_tasks(["libero_goal/3"], every) == ["libero_goal/3"] + [
        f"libero_goal/{i}" for i in range(10) if i != 3
    ]


def test_the_demo_spec_names_six_tasks():
    from pathlib import Path

    spec = (Path(__file__).resolve().parents[3] / "tools" / "demo-sweep.toml").read_text()
    assert len(wanted_tasks([], spec)) == 6


@pytest.mark.parametrize(
    "item, message",
    [("libero_goal/10", "libero_goal has tasks 0..9"), ("libero_gol", "unknown suite"), ("libero_10/x", "no task")],
)
def test_bad_items_say_what_is_wrong(item, message):
    with pytest.raises(SystemExit, match=message):
        wanted_tasks([item])


def test_spec_with_a_task_past_the_suite_is_rejected():
    with pytest.raises(SystemExit, match="libero_10/12"):
        wanted_tasks([], 'suites = ["libero_10"]\ntasks = [12]\n')
