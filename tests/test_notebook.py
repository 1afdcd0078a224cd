"""notebooks/quickstart.ipynb: committed without outputs, and executed top to
bottom on the CPU (nbclient, the default ``python3`` kernel from ipykernel);
what it displays and writes is checked."""

import json
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "quickstart.ipynb"


def read():
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(nb)
    return nb


def test_committed_without_outputs():
    nb = read()
    assert nb.metadata.kernelspec.name == "python3"
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code
    for c in code:
        assert c.outputs == [] and c.execution_count is None, c.source[:60]


@pytest.fixture(scope="module")
def executed(tmp_path_factory):
    cwd = tmp_path_factory.mktemp("notebook")
    nb = read()
    client = nbclient.NotebookClient(nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(cwd)}})
    client.execute()  # raises CellExecutionError on any failing cell
    return nb, cwd / "quickstart_outputs"


def outputs(nb, kind):
    return [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type in kind]


@pytest.mark.slow  # a fresh kernel compiles a planner
def test_runs_and_displays(executed):
    nb, _ = executed
    assert not outputs(nb, ("error",))
    data = [o.data for o in outputs(nb, ("display_data", "execute_result"))]
    mimes = [m for d in data for m in d]
    assert mimes.count("image/png") >= 6  # scene figure, final, overlay, strip, tree, progress
    assert "image/gif" in mimes and "text/html" in mimes  # the animation, the embedded MP4
    table = [d["text/markdown"] for d in data if "text/markdown" in d]
    assert table and "| seed |" in table[-1] and "success" in table[-1]
    text = "".join(o.get("text", "") for o in outputs(nb, ("stream",)))
    assert "final_loss" in text and "plan: 100%" in text.replace("\r", "\n")


def test_files_it_writes(executed):
    _, out = executed
    gif = iio.imread(out / "path.gif")
    mp4 = iio.imread(out / "path.mp4")
    assert gif.shape[0] == mp4.shape[0] == 24 and gif.shape[1:3] == mp4.shape[1:3] == (160, 160)
    assert gif.std() > 1 and mp4.std() > 1
    for name in ("final.png", "overlay.png", "strip.png", "tree.png", "progress.png"):
        img = iio.imread(out / name)
        assert img.ndim == 3 and img.std() > 1, name
    side = iio.imread(out / "overlay.png").shape[0]  # drawn at 480 px and cropped around the robot
    assert iio.imread(out / "overlay.png").shape[:2] == (side, side) and 64 <= side <= 480
    rows = json.loads((out / "bench.json").read_text())
    assert [r["seed"] for r in rows] == [1, 2, 3]
    for r in rows:
        assert 0.4 <= r["distance"] <= 0.6 and isinstance(r["success"], bool)
        assert np.isfinite(r["mean_joint_error"]) and r["plan_seconds"] > 0 and 1 <= r["iterations"] <= 12
        assert r["success"] == (r["path_collision_free"] and r["mean_joint_error"] < 0.05)
