import pytest

from langservo.tasktable import CONTEXTS, get_task, load_tasks


def test_table_has_the_papers_46_targets():
    rows = load_tasks()
    assert len(rows) == 46
    assert len({r.id for r in rows}) == 46
    assert {r.context for r in rows} == set(CONTEXTS)
    assert sorted({r.table_row for r in rows}) == list(range(1, 13))


def test_object_object_rows_have_place_constraints():
    for row in load_tasks():
        if row.interaction == "object-object":
            assert row.place_specs(), row.id
            assert all(s.source == "carried" for s in row.place_specs())
        assert all(s.source == "gripper" for s in row.grasp_specs())


def test_unknown_id():
    with pytest.raises(KeyError, match="valid ids"):
        get_task("zz99")
