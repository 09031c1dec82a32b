"""Open3D imported through vico leaves its plotly/Dash viewer unloaded until it is used."""

from __future__ import annotations

import subprocess
import sys
import textwrap


def run(code: str) -> str:
    done = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, check=False
    )
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


def test_open3d_after_vico_skips_dash_and_the_viewer_still_works() -> None:
    out = run(
        """
        import sys
        import vico.localizers  # installs the finder
        import numpy as np
        import open3d as o3d
        print("dash" in sys.modules, "plotly.graph_objects" in sys.modules)
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.eye(3)))
        fig = o3d.visualization.get_plotly_fig([pcd])  # loads the real module now
        print(type(fig).__module__, len(fig.data[0].x))
        print("dash" in sys.modules)
        # any other name of the module reaches the real one
        print(callable(sys.modules["open3d.visualization.draw_plotly"].get_point_object))
        """
    )
    assert out.splitlines() == [
        "False False",
        "plotly.graph_objs._figure 3",
        "True",
        "True",
    ]


def test_nothing_changes_when_open3d_came_first() -> None:
    out = run(
        """
        import sys
        import open3d
        from vico.datasets import open3d_import
        open3d_import.install()
        print("dash" in sys.modules, any(type(f).__name__ == "_Finder" for f in sys.meta_path))
        """
    )
    assert out == "True False"
