"""``python -m jaxaffine resect``: a good file per format, --ransac, --batch, and one-line
errors (file and line named, non-zero exit, no traceback) for each bad input.

The command runs in-process (``main``; one subprocess smoke test, in the slow tier), on
files of `M` points: each run compiles the command's one program for its file's shape,
shared by the runs of that shape."""

import json
import subprocess
import sys

import numpy as np
import pytest
from _programs import eager

from jaxaffine.__main__ import main

M = eager.M  # points per problem: the canonical eager resection's, whose program is the reference


def _weak_perspective_problem(seed, m=M, sigma=0.3):
    rng = np.random.default_rng(seed)
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))
    X = np.c_[rng.uniform(-50, 50, (m, 2)), np.zeros(m)]
    Y = 0.9 * X @ R[:2].T + rng.normal(0, 5, 2) + sigma * rng.normal(size=(m, 2))
    return X, Y


@pytest.fixture
def problem():
    return _weak_perspective_problem(0)


def _csv(path, X, Y, extra=""):
    with open(path, "w") as f:
        f.write("x,y,z,u,v" + extra + "\n")
        for x, y in zip(X, Y):
            f.write(",".join(f"{v:.17g}" for v in (*x, *y)) + "\n")
    return path


def _run(argv, capsys):
    rc = main(["resect", *argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_good_csv_matches_the_library(tmp_path, problem, capsys):
    X, Y = problem
    path = _csv(tmp_path / "pts.csv", X, Y)
    rc, out, err = _run([str(path)], capsys)
    assert rc == 0, err
    doc = json.loads(out)
    ref = eager.entries()["resect_weak_perspective"](X, Y, np.ones(M))  # the library's eager program
    assert doc["result"] == "successful" and doc["file"] == str(path)
    np.testing.assert_allclose(np.array([s["R"] for s in doc["solutions"]]), np.asarray(ref.R), atol=1e-12)
    np.testing.assert_allclose([s["cost"] for s in doc["solutions"]], np.asarray(ref.cost), rtol=1e-9)


def test_npz_ransac_and_output_file(tmp_path, problem, capsys):
    X, Y = problem
    Y = Y.copy()
    Y[:3] += 150.0  # three gross outliers
    np.savez(tmp_path / "pts.npz", X=X, Y=Y)
    out_path = tmp_path / "out.json"
    rc, out, err = _run(
        [str(tmp_path / "pts.npz"), "--model", "weak-perspective", "--ransac", "2.0", "-o", str(out_path)], capsys
    )
    assert rc == 0, err
    assert out == ""
    doc = json.loads(out_path.read_text())
    assert doc["inliers"][:3] == [False] * 3 and all(doc["inliers"][3:]) and doc["n_inliers"] == M - 3
    assert doc["model"] == "weak_perspective" and doc["threshold"] == 2.0


def test_perspective_with_K_file(tmp_path, capsys):
    rng = np.random.default_rng(1)
    K = np.array([[4000.0, 0, 250], [0, 4000.0, 250], [0, 0, 1]])
    X = np.c_[rng.uniform(-50, 50, (M, 2)), np.zeros(M)]
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))
    h = (X @ R.T + [0.0, 0.0, 8000.0]) @ K.T
    Y = h[:, :2] / h[:, 2:] + 0.3 * rng.normal(size=(M, 2))
    np.savez(tmp_path / "p.npz", X=X, Y=Y)
    np.savetxt(tmp_path / "K.txt", K)
    rc, out, err = _run([str(tmp_path / "p.npz"), "--model", "perspective", "--K", str(tmp_path / "K.txt")], capsys)
    assert rc == 0, err
    doc = json.loads(out)
    # a long-focal view: the planar ambiguity is weakly resolved, so check the fit itself
    Rc, tc, Kc = (np.array(doc["camera"][k]) for k in ("R", "t", "K"))
    hc = (X @ Rc.T + tc) @ Kc.T
    rms = float(np.sqrt(np.mean(np.sum((hc[:, :2] / hc[:, 2:] - Y) ** 2, -1))))
    assert rms < 0.6, rms  # noise 0.3 px
    np.testing.assert_allclose(doc["camera"]["K"], K)


def test_batch_axis_and_problem_column(tmp_path, capsys):
    X, Y = (np.stack(z) for z in zip(*[_weak_perspective_problem(s) for s in (2, 3, 4)]))
    np.savez(tmp_path / "b.npz", X=X, Y=Y)
    rc, out, err = _run([str(tmp_path / "b.npz"), "--batch"], capsys)
    assert rc == 0, err
    doc = json.loads(out)
    assert [p["problem"] for p in doc["problems"]] == [0, 1, 2]
    ref = eager.entries()["resect_weak_perspective"]
    for b in range(3):
        R_ref = np.asarray(ref(X[b], Y[b], np.ones(M)).R)
        np.testing.assert_allclose(np.array([s["R"] for s in doc["problems"][b]["solutions"]]), R_ref, atol=1e-12)
    # the same as rows with a problem column (problem 7 has one point fewer: padded)
    prob = np.repeat([5, 6, 7], M)
    keep = np.ones(3 * M, bool)
    keep[-1] = False
    np.savez(tmp_path / "c.npz", X=X.reshape(-1, 3)[keep], Y=Y.reshape(-1, 2)[keep], problem=prob[keep])
    rc, out, err = _run([str(tmp_path / "c.npz"), "--batch"], capsys)
    assert rc == 0, err
    doc2 = json.loads(out)
    assert [p["problem"] for p in doc2["problems"]] == [5, 6, 7]
    np.testing.assert_allclose(
        doc2["problems"][0]["solutions"][0]["R"], doc["problems"][0]["solutions"][0]["R"], atol=1e-12
    )
    w7 = np.r_[np.ones(M - 1), 0.0]  # problem 7 without its last point
    R7 = np.asarray(ref(X[2], Y[2], w7).R[0])
    np.testing.assert_allclose(doc2["problems"][2]["solutions"][0]["R"], R7, atol=1e-12)


def _lines(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


BAD = {
    "missing column": ("x,y,u\n1,2,3\n", "pts.csv", ["pts.csv:1", "misses column(s) v"]),
    "non-numeric": ("x,y,u,v\n0,0,1,1\n1,0,2,1\n0,1,abc,2\n", "pts.csv", ["pts.csv:4", "not a number: 'abc'"]),
    "too few points": ("x,y,u,v\n0,0,1,1\n1,0,2,1\n", "pts.csv", ["pts.csv", "at least 3"]),
    "nan": ("x,y,u,v\n0,0,1,1\n1,0,2,1\n0,1,nan,2\n", "pts.csv", ["pts.csv:4", "non-finite"]),
    "short row": ("x,y,u,v\n0,0,1,1\n1,0,2\n", "pts.csv", ["pts.csv:3", "3 fields"]),
    "colinear": (
        "x,y,z,u,v\n" + "".join(f"{i},{i},0,{i + 1},{i + 1 + (i == 3)}\n" for i in range(M)),
        "pts.csv",
        ["pts.csv", "degenerate_points", "colinear"],
    ),
    "not a csv": ("\x00\x01", "pts.npz", ["pts.npz", "cannot read as .npz"]),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_gives_one_line(case, tmp_path, capsys):
    text, name, needles = BAD[case]
    path = _lines(tmp_path, name, text)
    rc, out, err = _run([str(path)], capsys)
    assert rc != 0 and out == ""
    assert err.count("\n") == 1 and err.startswith("error: "), err
    for n in needles:
        assert n in err, (n, err)


@pytest.mark.parametrize(
    "K_text, needle",
    [
        ("1 0 0\n0 1 0\n", "9 numbers"),
        ("800 0 320\n0 800 240\n0 0 x\n", "not a number"),
        ("800 0 320\n5 800 240\n0 0 1\n", "upper triangular"),
        ("-800 0 320\n0 800 240\n0 0 1\n", "fx, fy > 0"),
    ],
)
def test_malformed_K(K_text, needle, tmp_path, problem, capsys):
    X, Y = problem
    path = _csv(tmp_path / "pts.csv", X, Y)
    K = _lines(tmp_path, "K.txt", K_text)
    rc, out, err = _run([str(path), "--model", "perspective", "--K", str(K)], capsys)
    assert rc == 2 and out == "" and err.count("\n") == 1
    assert "K.txt" in err and needle in err, err


def test_missing_K_and_file(tmp_path, capsys):
    rc, _, err = _run([str(tmp_path / "none.csv"), "--model", "perspective"], capsys)
    assert rc == 2 and "--K" in err
    rc, _, err = _run([str(tmp_path / "none.csv")], capsys)
    assert rc == 2 and "none.csv" in err and "cannot read" in err


@pytest.mark.slow  # the one subprocess smoke test of the command
def test_subprocess_never_prints_a_traceback(tmp_path):
    path = _lines(tmp_path, "bad.csv", "x,y,u,v\n0,0,1,1\n1,zz,2,1\n")
    out = subprocess.run(
        [sys.executable, "-m", "jaxaffine", "resect", str(path)], capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 2
    assert "Traceback" not in out.stderr and out.stderr.strip().count("\n") == 0
    assert "bad.csv:3" in out.stderr
