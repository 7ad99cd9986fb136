"""``ntdm evaluate``'s run arguments: METHOD=DIR parsing and one folder per method name."""
import pytest

from ntdm.commands.evaluate import _run, _unique_methods


def test_a_bare_folder_is_ntdm_and_a_named_one_splits_at_the_first_equals(tmp_path):
    d = tmp_path / "infer"
    d.mkdir()
    assert _run(str(d)) == ("NTDM", str(d))
    assert _run(f"NTDM 16 epochs={d}") == ("NTDM 16 epochs", str(d))
    # a missing folder: the first "=" (the error then names that folder)
    assert _run("a=b=c") == ("a", "b=c")


def test_an_equals_sign_in_the_name_or_the_folder_is_kept(tmp_path):
    plain, odd = tmp_path / "infer", tmp_path / "w=8"
    plain.mkdir()
    odd.mkdir()
    assert _run(f"flip w=8={plain}") == ("flip w=8", str(plain))  # the name holds "="
    assert _run(f"flip={odd}") == ("flip", str(odd))  # the folder does
    assert _run(str(odd)) == ("NTDM", str(odd))  # a bare folder whose name holds "="


def test_two_folders_under_one_name_are_refused(tmp_path):
    assert _unique_methods([("NTDM", "a"), ("net", "b")]) == {"NTDM": "a", "net": "b"}
    with pytest.raises(ValueError, match=r"method 'NTDM' is given twice \(a and b\)"):
        _unique_methods([("NTDM", "a"), ("NTDM", "b")])


def test_the_command_line_reports_a_repeated_method(tmp_path, capsys):
    from ntdm.cli import main

    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    assert main(["evaluate", str(a), str(b), "--data", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "method 'NTDM' is given twice" in capsys.readouterr().err
