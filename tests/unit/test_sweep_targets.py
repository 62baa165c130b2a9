"""What `throwctl sweep` reads: target files, floor grids, object lists, and how a batch is laid out."""
import pytest

from throwctl.app.sweep import SweepError, parse_objects, parse_targets
from throwctl.scale.batch import expand


def test_a_targets_file_takes_comments_blank_lines_and_an_optional_normal(tmp_path):
    f = tmp_path / "t.txt"
    f.write_text("# bins\n1.2 0 0\n\n1.7 0.1 0.7  -1 0 0   # the board\n")
    assert parse_targets(str(f)) == [((1.2, 0.0, 0.0), (0.0, 0.0, 1.0)), ((1.7, 0.1, 0.7), (-1.0, 0.0, 0.0))]


@pytest.mark.parametrize("text, where", [("1.2 0\n", ":1:"), ("1 2 3\n1 2 x\n", ":2:"), ("1 2 nan\n", ":1:"),
                                         ("# nothing\n", "no targets")])
def test_a_bad_targets_file_names_the_line(tmp_path, text, where):
    f = tmp_path / "t.txt"
    f.write_text(text)
    with pytest.raises(SweepError, match=where):
        parse_targets(str(f))


def test_a_grid_includes_both_ends_on_the_floor_or_at_a_height():
    g = parse_targets("1.2:2.0:0.2,-0.4:0.4:0.4")
    assert len(g) == 5 * 3 and g[0] == ((1.2, -0.4, 0.0), (0.0, 0.0, 1.0)) and g[-1][0] == (2.0, 0.4, 0.0)
    assert {p[2] for p, _ in parse_targets("1:2:0.5,0:0:1,0.3")} == {0.3}
    with pytest.raises(SweepError, match="more than"):
        parse_targets("0:100:0.01,0:1:0.5")


def test_objects_are_named_from_the_known_ones():
    assert parse_objects("ball, box, dart5") == ["ball", "box", "dart5"]
    with pytest.raises(SweepError, match="choose from ball, box, dart1, dart2, dart3, dart4, dart5"):
        parse_objects("ball,dart")


def test_a_dart_object_is_that_dart_whatever_ball_the_rig_has():
    from throwctl.rig import Rig
    from throwctl.scale.batch import projectile_section
    section = projectile_section(Rig.model_validate({}).model_dump()["projectile"], "dart2")
    p = Rig.model_validate({"projectile": section}).projectile
    assert (p.shape, p.dart, p.mass_kg) == ("dart", 2, 4.39e-3)


def test_a_batch_is_targets_by_objects_by_seeds_indexed_in_order():
    specs = expand([((1, 0, 0), (0, 0, 1)), ((2, 0, 0), (0, 0, 1))], ["ball", "box"], [5, 6])
    assert [s.index for s in specs] == list(range(8))
    assert [(s.target[0], s.object, s.seed) for s in specs[:4]] == [(1, "ball", 5), (1, "ball", 6),
                                                                     (1, "box", 5), (1, "box", 6)]
