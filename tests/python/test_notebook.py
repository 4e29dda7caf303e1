"""docs/notebook.md runs: its ```python blocks, in order, in one namespace (as notebook cells),
against a coordinator and a C++ worker started by the fixtures."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path
from typing import Any, Dict, List

from conftest import SOURCE_DIR, Cluster

NOTEBOOK = SOURCE_DIR / "docs" / "notebook.md"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def python_blocks(markdown: str) -> List[str]:
    """The bodies of the ```python fenced blocks, in order."""
    return re.findall(r"^```python\n(.*?)^```$", markdown, flags=re.MULTILINE | re.DOTALL)


def test_python_blocks_are_found() -> None:
    blocks = python_blocks(NOTEBOOK.read_text())
    assert len(blocks) == 4
    assert "rpgpe.Client" in blocks[0] and "client.watch" in blocks[1]
    assert "savefig" in blocks[2] and "rpgpe.train" in blocks[3]


def test_notebook_runs_and_plots_the_learning_curve(cluster: Cluster, tmp_path: Path,
                                                    monkeypatch) -> None:
    cluster.start_worker(threads=2)
    cluster.wait_for_workers(1)
    png = tmp_path / "learning-curve.png"
    monkeypatch.setenv("RPGPE_COORDINATOR", cluster.address)
    monkeypatch.setenv("RPGPE_NOTEBOOK_PNG", str(png))
    monkeypatch.chdir(tmp_path)

    namespace: Dict[str, Any] = {"__name__": "__notebook__"}
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        for index, block in enumerate(python_blocks(NOTEBOOK.read_text())):
            exec(compile(block, f"{NOTEBOOK}:python block {index}", "exec"), namespace)
    printed = out.getvalue()

    job = namespace["job"]
    assert job.state == "succeeded", printed
    assert job.iteration == 30
    assert f"submitted {job.id}" in printed and "succeeded after 30 iterations" in printed
    assert "lq 1 (" in printed  # the catalog cell listed lq
    assert printed.count("mean return") == 30  # one watch line per iteration

    # The PNG exists and is a PNG.
    assert png.is_file() and png.stat().st_size > 1000
    assert png.read_bytes()[:8] == PNG_SIGNATURE

    # The plotted curve is the job's history: the mean return line and the test returns.
    client = cluster.client()
    history = client.history(job.id)
    ax_return = namespace["ax_return"]
    lines = {line.get_label(): line for line in ax_return.get_lines()}
    assert lines["mean return"].get_ydata().tolist() == history.mean_return.tolist()
    assert lines["mean return"].get_xdata().tolist() == list(range(30))
    tested = [0, 10, 20]  # iteration % test_interval == 0
    assert lines["test return"].get_xdata().tolist() == tested
    assert lines["test return"].get_ydata().tolist() == history.test_return[tested].tolist()
    assert namespace["result"].test_return == client.result(job.id).test_return
    # The curve climbs, as the page says: the last ten iterations' mean return is above the
    # first three's (deterministic for this seed; it holds by over 1.4 for each of seeds
    # 1..12 with these settings, so it is not a property of one lucky stream).
    assert history.mean_return[-10:].mean() > history.mean_return[:3].mean()
    namespace["plt"].close("all")
    # rpgpe.train in the notebook's process: the history the C++ worker gave, bit for bit.
    assert namespace["same"] is True, printed
    assert "in-process: the same history as the service's" in printed
    assert namespace["run"].history.eta.tobytes() == history.eta.tobytes()
