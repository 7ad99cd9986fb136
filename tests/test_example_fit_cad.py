"""examples/fit_cad.py at its small size: every fit comes closer to its CAD model than the
template scaled alone."""
from _examples import run_example


def test_fit_cad_comes_closer_than_the_undeformed_template(tmp_path):
    res = run_example("fit_cad", tmp_path)
    for m in res["models"]:
        assert m["chamfer_rel"] < 0.6 * m["template_chamfer_rel"], m
        assert m["flipped_faces"] >= 0
