"""Which LAMMPS runs: the version check and its refusal, the probe of what runs use, and how the
plugin is compiled for, and loaded from, a LAMMPS that is not the default wheel."""

import dataclasses
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import beam_case

from deto_lammps.errors import UnsupportedLammps
from deto_lammps.setup.problem import resolve_model
from deto_lammps.solvers.lammps import plugin as plugin_module
from deto_lammps.solvers.lammps.build import (
    MINIMUM_VERSION,
    PROBE_COMMANDS,
    PYTHON_METHODS,
    check_supported,
    current_build,
    probe,
    version_label,
)
from deto_lammps.solvers.lammps.plugin import (PluginBuildError, PluginEnvironment, check_private, compile_command,
                                               header_dir, plugin_environment)

REPO = Path(__file__).parents[1]
SITE_PYTHON = os.environ.get("DETO_TEST_SITE_PYTHON")
pytestmark = pytest.mark.versions


def test_version_labels_are_lammps_own_names():
    assert version_label(20230802) == "2 Aug 2023"
    assert version_label(20210929) == "29 Sep 2021"
    assert version_label(20250722) == "22 Jul 2025"


def test_this_lammps_is_described_and_supported():
    build = current_build()
    assert build.version >= MINIMUM_VERSION and build.missing == ()
    assert build.library is not None and build.library.exists() and "lammps" in build.library.name
    assert build.has_package("MOLECULE")
    assert build.integer_sizes in ("LAMMPS_SMALLBIG", "LAMMPS_BIGBIG", "LAMMPS_SMALLSMALL")
    check_supported(build)  # no exception


def test_an_older_lammps_is_refused_in_one_line_naming_version_minimum_and_what_it_lacks():
    old = dataclasses.replace(current_build(), version=20200303, missing=("FIRE 2.0 (min_modify alpha0 / tmax)",))
    with pytest.raises(UnsupportedLammps) as err:
        check_supported(old)
    text = str(err.value)
    assert "\n" not in text
    assert "3 Mar 2020 (20200303)" in text and f"({MINIMUM_VERSION})" in text and "FIRE 2.0" in text
    # a new enough LAMMPS that lacks something is refused too, naming it
    lacking = dataclasses.replace(current_build(), missing=("the MOLECULE package (atom_style bond)",))
    with pytest.raises(UnsupportedLammps, match="lacks the MOLECULE package"):
        check_supported(lacking)


class _FakeLammps:
    """A LAMMPS Python object whose commands fail where told to (as a build without them would)."""

    has_exceptions = True

    def __init__(self, failing, methods=PYTHON_METHODS):
        self.failing = failing
        for name in methods:
            setattr(self, name, lambda *a, **k: None)
        self.commands_string = self._commands

    def _commands(self, text):
        if any(word in text for word in self.failing):
            raise Exception(f"ERROR: Unknown command: {text.splitlines()[0]}")


def test_the_probe_names_each_missing_feature_and_nothing_else():
    assert probe(_FakeLammps(failing=())) == ()
    missing = probe(_FakeLammps(failing=("is_file", "bondmax")))
    assert missing == ("the is_file() variable function (stop requests)", "fix halt on bondmax (runaway stops)")
    # without the MOLECULE package nothing else can be probed, and that is what it says
    assert probe(_FakeLammps(failing=("atom_style bond",))) == ("the MOLECULE package (atom_style bond)",)
    fake = _FakeLammps(failing=(), methods=[m for m in PYTHON_METHODS if m != "gather"])
    assert probe(fake) == ("lammps.gather() in its Python module",)
    assert len(PROBE_COMMANDS) >= 5


def test_the_probe_passes_on_this_lammps_itself():
    import lammps

    lmp = lammps.lammps(cmdargs=["-nocite", "-log", "none", "-screen", "none"])
    try:
        assert probe(lmp) == ()
    finally:
        lmp.close()


def test_a_plugin_cache_that_others_can_write_is_refused(tmp_path, monkeypatch):
    private = tmp_path / "mine"
    private.mkdir(mode=0o700)
    check_private(private)  # fine
    shared = tmp_path / "shared"
    shared.mkdir()
    os.chmod(shared, 0o777)
    with pytest.raises(PluginBuildError, match="writable by other users"):
        check_private(shared)
    with pytest.raises(PluginBuildError, match="writable by other users"):
        check_private(shared / "abc" / "bond_detoplugin.so")  # below a shared folder
    sticky = tmp_path / "sticky"
    sticky.mkdir()
    os.chmod(sticky, 0o1777)  # like /tmp: only an entry's owner renames it
    (sticky / "mine").mkdir(mode=0o700)
    check_private(sticky / "mine")
    # the whole route: a shared DETO_LAMMPS_CACHE makes plugin_path refuse before it builds
    monkeypatch.setenv("DETO_LAMMPS_CACHE", str(shared))
    with pytest.raises(PluginBuildError, match="not private"):
        plugin_module.plugin_path()
    assert not any(shared.iterdir())
    # and an existing plugin someone else could have replaced is not loaded either
    monkeypatch.setenv("DETO_LAMMPS_CACHE", str(private))
    target = plugin_module.plugin_path()
    os.chmod(target, 0o777)
    with pytest.raises(PluginBuildError, match="writable by other users"):
        plugin_module.plugin_path()
    os.chmod(target, 0o755)
    assert plugin_module.plugin_path() == target


def test_headers_are_found_from_lammps_dir_then_the_wheel_then_the_library_prefix(tmp_path, monkeypatch):
    build = current_build()
    monkeypatch.delenv("LAMMPS_DIR", raising=False)
    prefix = tmp_path / "site"
    (prefix / "include" / "lammps").mkdir(parents=True)
    (prefix / "include" / "lammps" / "bond.h").write_text("// stand-in")
    (prefix / "lib64").mkdir()
    library = prefix / "lib64" / "liblammps.so"
    library.write_bytes(b"")
    site = dataclasses.replace(build, module=tmp_path / "python" / "lammps", library=library)
    assert header_dir(site) == prefix / "include" / "lammps"  # cmake --install's layout
    source = tmp_path / "lammps-src"
    (source / "src").mkdir(parents=True)
    (source / "src" / "bond.h").write_text("// stand-in")
    monkeypatch.setenv("LAMMPS_DIR", str(source))
    assert header_dir(site) == source / "src"
    monkeypatch.delenv("LAMMPS_DIR")
    with pytest.raises(PluginBuildError, match="set LAMMPS_DIR"):
        header_dir(dataclasses.replace(site, library=tmp_path / "nowhere" / "lib" / "liblammps.so"))


def test_the_plugin_environment_is_read_once_and_handed_down(tmp_path, monkeypatch):
    env = plugin_environment({"XDG_CACHE_HOME": str(tmp_path / "xdg"), "CXX": "", "LAMMPS_DIR": str(tmp_path)})
    assert env == PluginEnvironment(plugin=None, cache=tmp_path / "xdg" / "deto_lammps", cxx=None,
                                    lammps_dir=tmp_path, mpi_include=None)
    assert plugin_environment({"DETO_LAMMPS_CACHE": "/c", "XDG_CACHE_HOME": "/x"}).cache == Path("/c")
    # what is handed down wins over the process's environment, read only where none is given
    source = tmp_path / "lammps-src"
    (source / "src").mkdir(parents=True)
    (source / "src" / "bond.h").write_text("// stand-in")
    monkeypatch.setenv("LAMMPS_DIR", str(tmp_path / "elsewhere"))
    build = dataclasses.replace(current_build(), library=tmp_path / "nowhere" / "lib" / "liblammps.so")
    assert header_dir(build, dataclasses.replace(env, lammps_dir=source)) == source / "src"
    missing = dataclasses.replace(env, plugin=tmp_path / "none.so")
    with pytest.raises(PluginBuildError, match="DETO_LAMMPS_PLUGIN = .*none.so does not exist"):
        plugin_module.resolve_plugin(missing)


def test_the_compile_follows_the_library_abi(monkeypatch):
    """Integer sizes, the C++ string ABI and the MPI flavour come from the library, and an
    MPICH-like library without headers gets the minimal MPI types header."""
    build = current_build()
    monkeypatch.delenv("MPI_INCLUDE", raising=False)
    cmd = compile_command(dataclasses.replace(build, old_cxx_abi=True, integer_sizes="LAMMPS_BIGBIG"), "out.so")
    assert "-D_GLIBCXX_USE_CXX11_ABI=0" in cmd and "-DLAMMPS_BIGBIG" in cmd
    assert f"-l:{build.library.name}" in cmd and "-DLAMMPS_SMALLBIG" not in cmd
    assert "-D_GLIBCXX_USE_CXX11_ABI=0" not in compile_command(dataclasses.replace(build, old_cxx_abi=False), "o")
    monkeypatch.setattr(plugin_module.sys, "prefix", "/nonexistent")
    monkeypatch.setattr(plugin_module.sys, "base_prefix", "/nonexistent")
    monkeypatch.setattr(plugin_module, "_wrapper_include_dirs", lambda: [])
    cmd = compile_command(dataclasses.replace(build, mpi_comm_bytes=4), "out.so")
    assert f"-I{plugin_module.MPICH_ABI_HEADERS}" in cmd
    with pytest.raises(PluginBuildError, match="Open MPI"):
        compile_command(dataclasses.replace(build, mpi_comm_bytes=8), "out.so")


def test_two_engines_with_the_plugin_live_side_by_side(rng):
    """LAMMPS before 2025 ignores a second ``plugin load`` of a style in one process; the
    engine registers bond_style deto with each instance itself, so both solve (and agree)."""
    from deto_lammps.solvers.lammps.engine import LammpsEngine

    model = resolve_model(beam_case(8, 3, force=-0.5, material={"law": "tanh", "a": 10.0}))
    k = model.bond_stiffness(rng.uniform(0.4, 1.0, model.lattice.n_particles))
    with LammpsEngine(model, ftol=1e-9) as first, LammpsEngine(model, ftol=1e-9) as second:
        a, b = first.solve(k), second.solve(k)
    np.testing.assert_allclose(a.positions, b.positions, atol=1e-9)


@pytest.mark.skipif(not SITE_PYTHON, reason="no DETO_TEST_SITE_PYTHON: a Python whose lammps module is an older "
                    "site build, with deto_lammps installed (.ci/run makes one on Debian's python3-lammps)")
def test_refusal_below_the_range_on_a_real_older_lammps(tmp_path):
    """A site's older LAMMPS (Debian's python3-lammps, 29 Sep 2021, in .ci/run) with the minimum
    raised above it: deto run stops with one line naming it, and writes nothing."""
    version = int(subprocess.run([SITE_PYTHON, "-c", "import lammps; print(lammps.__version__)"],
                                 capture_output=True, text=True, check=True).stdout)
    script = ("import sys; import deto_lammps.solvers.lammps.build as b; b.MINIMUM_VERSION = int(sys.argv[1]); "
              "from deto_lammps.cli import main; raise SystemExit(main(['run', sys.argv[2], '--out', sys.argv[3]]))")
    done = subprocess.run([SITE_PYTHON, "-c", script, str(version + 1), str(REPO / "cases" / "quick.toml"),
                           str(tmp_path / "out")], capture_output=True, text=True, timeout=300)
    errors = [line for line in done.stderr.splitlines() if line.startswith("deto: error:")]
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr
    assert len(errors) == 1, done.stderr
    assert f"({version}) from" in errors[0] and f"({version + 1})" in errors[0] and "untested" in errors[0]
    assert not (tmp_path / "out").exists()


def test_the_stated_range_is_the_checked_one():
    """pyproject's lammps requirement, the README and the site guide state the minimum the check
    enforces, and the guide's no-deps install lists every other dependency of pyproject."""
    import tomllib

    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    lammps_req = next(d for d in project["dependencies"] if d.startswith("lammps"))
    year, month, day = MINIMUM_VERSION // 10000, MINIMUM_VERSION // 100 % 100, MINIMUM_VERSION % 100
    assert lammps_req.endswith(f">={year}.{month}.{day}")
    label = version_label(MINIMUM_VERSION)
    guide = (REPO / "docs" / "guides" / "site-lammps.md").read_text()
    assert f"{label} and newer" in guide and f"Runs need LAMMPS {label} or newer" in (REPO / "README.md").read_text()
    line = next(line for line in guide.splitlines() if line.startswith('pip install "numpy'))
    listed = sorted(word.strip('"') for word in line.split()[2:])
    assert listed == sorted(d for d in project["dependencies"] if not d.startswith("lammps"))


def test_cmake_lammps_dir_leads_to_its_prefix(tmp_path, monkeypatch):
    """LAMMPS_DIR as CMake means it (the folder of LAMMPSConfig.cmake) finds PREFIX/include/lammps."""
    prefix = tmp_path / "usr"
    config = prefix / "lib" / "x86_64-linux-gnu" / "cmake" / "LAMMPS"
    config.mkdir(parents=True)
    (config / "LAMMPSConfig.cmake").write_text("# stand-in")
    (prefix / "include" / "lammps").mkdir(parents=True)
    (prefix / "include" / "lammps" / "bond.h").write_text("// stand-in")
    monkeypatch.setenv("LAMMPS_DIR", str(config))
    site = dataclasses.replace(current_build(), module=tmp_path / "py" / "lammps", library=tmp_path / "x" / "lib.so")
    assert header_dir(site) == prefix / "include" / "lammps"


def test_the_summary_names_the_lammps_of_the_run(tmp_path):
    import json

    from deto_lammps.cli import main

    out = tmp_path / "q"
    # no 0-1 evaluation: after 2 iterations its design has the load on void, and FIRE runs to its cap
    main(["run", str(REPO / "cases" / "quick.toml"), "--out", str(out), "--quiet",
          "--set", "optimizer.max_iterations=2", "--set", "output.pictures=false", "--set", "output.zero_one=false"])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["lammps_version"] == current_build().version
    # where the time went: the engine's phases, within the run's wall time
    spent = summary["engine_seconds"]
    assert set(spent) == {"minimize", "predict", "bond_coeff", "gather", "other"}
    assert min(spent.values()) >= 0.0 and spent["minimize"] > 0.0
    assert sum(spent.values()) <= summary["wall_seconds"]
    main(["run", str(REPO / "cases" / "quick.toml"), "--out", str(tmp_path / "n"), "--quiet",
          "--set", "optimizer.max_iterations=2", "--set", "output.pictures=false", "--set", "solver.engine=newton"])
    summary = json.loads((tmp_path / "n" / "summary.json").read_text())
    assert summary["lammps_version"] is None and summary["engine_seconds"] is None
