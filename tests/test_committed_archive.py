"""The committed reproducibility archive regenerates its figures and tables on the CPU."""

import json
from pathlib import Path

from typer.testing import CliRunner

from hopper.archive import group_by_configuration, open_archive
from hopper.cli.app import app

ARCHIVE = Path(__file__).resolve().parent.parent / "archive"


def test_every_committed_archive_is_indexed_and_opens():
    index = json.loads((ARCHIVE / "index.json").read_text())
    files = sorted(p.name for p in ARCHIVE.glob("*.h5"))
    assert files and sorted(index) == files
    for name, entry in index.items():
        campaign = open_archive(ARCHIVE / name)
        assert campaign.n_trials == entry["trials"]


def test_figures_and_tables_regenerate_from_the_committed_archive(tmp_path):
    """One command over every committed archive; archives of different base
    configurations (100 particles at X = 10; 100, 200 and 800 at X = 30) are drawn
    apart, and the g-sweeps run with RK4 at g = 1e-2 and the implicit method at
    g = 1e-3 are joined (--across-numerics)."""
    files = [str(p) for p in sorted(ARCHIVE.glob("*.h5"))]
    groups = group_by_configuration(files, across_numerics=True)
    members = {label: sorted(Path(m).name for m in ms) for label, ms in groups}
    assert members == {
        "half_width-10.0_n_particles-100": ["cpu_N100_g002_g005.h5", "cpu_N100_narrow_exit.h5"],
        "half_width-30.0_n_particles-100": ["cpu_N100_X30_g1e-2.h5", "cpu_N100_X30_g1e-3_implicit.h5",
                                            "cpu_N100_X30_g1e-4_implicit.h5", "cpu_N100_X30_g3e-3_implicit.h5",
                                            "cpu_N100_X30_g3e-4_implicit.h5"],
        "half_width-30.0_n_particles-200": ["cpu_N200_g1e-4_implicit.h5", "cpu_N200_g3e-3_implicit.h5", "cpu_N200_g3e-4_implicit.h5",
                                            "gpu_N200_g1e-2.h5", "gpu_N200_g1e-3_implicit.h5"],
        "half_width-30.0_n_particles-800": ["cpu_N800_g1e-2_fig5.h5", "cpu_N800_g1e-3_implicit.h5", "cpu_N800_g1e-4_implicit.h5",
                                            "cpu_N800_g3e-3_implicit.h5", "cpu_N800_g3e-4_implicit.h5", "gpu_N800_g1e-2.h5"],
    }
    figures = ["figures", *files, "--out", str(tmp_path / "fig"), "--paper", "--formats", "png", "--across-numerics"]
    r = CliRunner().invoke(app, figures)
    assert r.exit_code == 0, r.output
    assert (tmp_path / "fig" / "p_clog_by_configuration.png").stat().st_size > 10_000  # side by side
    for label, _ in groups:
        assert (tmp_path / "fig" / label / "fig3a.png").stat().st_size > 10_000
        assert (tmp_path / "fig" / label / "fig9a.png").exists()
    r = CliRunner().invoke(app, ["fit", *files, "--out", str(tmp_path / "tab"), "--bootstrap", "50", "--across-numerics"])
    assert r.exit_code == 0, r.output
    for label, _ in groups:
        assert any((tmp_path / "tab" / label).glob("*.csv"))
