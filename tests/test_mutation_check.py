"""The mutation check's own machinery (tools/mutation_check.py), on a tiny repository of its own:
no bpy, a few short pytest runs."""

import os
import sys
import textwrap

import pytest

from tools import mutation_check as mc

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _tiny_repo(tmp_path):
    """calc.area(r) = 3 r^2 and one test that checks it at r = 2 (12)."""
    src = tmp_path / "src"
    (src / "tests").mkdir(parents=True)
    (src / "calc.py").write_text("# the area of a hexagon-ish thing\n"
                                 "def area(r):\n    return 3.0 * r * r\n")
    (src / "tests" / "test_calc.py").write_text(textwrap.dedent("""
        import os, sys
        sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        import calc

        def test_area():
            assert calc.area(2.0) == 12.0
    """))
    (src / ".git").mkdir()                       # left out of the copy
    (src / ".git" / "HEAD").write_text("ref: x\n")
    return src


def _m(id_, old, new, tests=("tests/test_calc.py",)):
    return mc.Mutant(id_, f"mutant {id_}", "calc.py", old, new, tuple(tests))


def test_killed_survived_and_errors_on_a_tiny_repository(tmp_path):
    src = _tiny_repo(tmp_path)
    before = (src / "calc.py").read_bytes()
    mutants = [
        _m("square-dropped", "3.0 * r * r", "3.0 * r"),           # area(2) = 6: caught
        _m("comment", "hexagon-ish", "square-ish"),               # changes nothing: survives
        _m("moved", "4.0 * r * r", "4.0 * r"),                    # old text not in the file
        _m("no-tests", "3.0 * r * r", "3.0 * r", ("tests/test_calc.py", "-k", "nothing_here")),
    ]
    res = mc.check(mutants, src=str(src), jobs=2, timeout=120, python=sys.executable)
    got = {r.id: r for r in res}
    assert [r.id for r in res] == [m.id for m in mutants]       # results in list order
    assert got["square-dropped"].outcome == "killed"
    assert got["comment"].outcome == "survived"
    # A mutant whose code moved is an error that says so, never a survivor.
    assert got["moved"].outcome == "error"
    assert "found 0 times" in got["moved"].detail
    assert "update the mutant list" in got["moved"].detail
    # pytest's exit code 5 (nothing collected) is an error, not a pass.
    assert got["no-tests"].outcome == "error" and "exit code 5" in got["no-tests"].detail
    assert (src / "calc.py").read_bytes() == before               # the source is never touched
    table = mc.format_table(res)
    assert "SURVIVED" in table and "killed" in table and "ERROR" in table


def test_a_selection_failing_without_the_mutant_is_an_error_with_baseline(tmp_path):
    src = _tiny_repo(tmp_path)
    (src / "tests" / "test_broken.py").write_text("def test_broken():\n    assert False\n")
    m = _m("any", "3.0 * r * r", "3.0 * r", ("tests/test_broken.py",))
    r, = mc.check([m], src=str(src), timeout=120, baseline=True, python=sys.executable)
    assert r.outcome == "error" and "without the mutant" in r.detail


def test_the_copy_leaves_out_git_and_caches(tmp_path):
    src = _tiny_repo(tmp_path)
    (src / "__pycache__").mkdir()
    (src / "__pycache__" / "calc.cpython-311.pyc").write_bytes(b"stale")
    dest = mc.copy_repository(str(src), str(tmp_path / "w"))
    assert os.path.basename(dest) == "repo"        # an identifier: pytest imports the root
    assert sorted(os.listdir(dest)) == ["calc.py", "tests"]


def test_applied_restores_the_file_byte_for_byte(tmp_path):
    f = tmp_path / "m.py"
    original = "x = 1  # é\r\ny = 2\r\n\n".encode("utf-8") + b"\xff\xfe"   # CRLF, UTF-8, junk
    f.write_bytes(original)
    m = mc.Mutant("y", "y", "m.py", "y = 2", "y = 3", ())
    with pytest.raises(RuntimeError):
        with mc.applied(str(tmp_path), m):
            assert f.read_bytes() == original.replace(b"y = 2", b"y = 3")
            raise RuntimeError("the tests crashed")
    assert f.read_bytes() == original
    twice = mc.Mutant("x", "x", "m.py", "\r\n", "\n", ())
    with pytest.raises(mc.MutantError, match="found 2 times"):
        with mc.applied(str(tmp_path), twice):
            pass
    assert f.read_bytes() == original


def test_exit_codes():
    assert mc.classify(1)[0] == "killed"
    assert mc.classify(0)[0] == "survived"
    for code in (None, 2, 3, 4, 5, -9):
        assert mc.classify(code)[0] == "error"


def test_list_and_options(capsys):
    assert mc.main(["--list"]) == 0
    out = capsys.readouterr().out
    for m in mc.MUTANTS:
        assert m.id in out
    assert mc.main(["--list", "--only", "haze-sign"]) == 0
    out = capsys.readouterr().out
    assert "haze-sign" in out and "cie-luminance" not in out
    with pytest.raises(SystemExit) as e:
        mc.main(["--only", "no-such-mutant"])
    assert e.value.code == 2 and "no-such-mutant" in capsys.readouterr().err


def test_every_mutant_applies_to_the_current_code():
    """Each mutant's old text occurs exactly once and its test files exist: when code moves,
    this fails until the list in tools/mutation_check.py is updated."""
    ids = [m.id for m in mc.MUTANTS]
    assert len(ids) == len(set(ids))
    for m in mc.MUTANTS:
        assert mc.count_old(ROOT, m) == 1, (m.id, m.file)
        assert m.old != m.new
        assert m.tests, m.id
        for t in m.tests:
            if t.startswith("tests/"):
                assert os.path.isfile(os.path.join(ROOT, t.split("::")[0])), (m.id, t)
