"""A Ctrl-C at any moment before a run listens for signals (imports, reading the case, building
the problem) ends ``deto`` with one line and exit status 130, never a traceback.

Each process is held at a known point (an import, or a function of the run's start) by a
blocker installed before ``deto`` starts; it says so on stdout, and only then gets its SIGINT."""

import signal
import subprocess
import sys
import textwrap

import pytest
from conftest import beam_toml

# Runs ``deto ARGS`` as the console script does, after installing the blocker: either a module
# whose import waits, or a function (module:name) that waits when called.
DRIVER = textwrap.dedent("""
    import importlib.abc, importlib, sys, time
    mode, target, *args = sys.argv[1:]

    def wait():
        print("HELD", flush=True)
        time.sleep(60)  # the SIGINT raises KeyboardInterrupt here

    if mode == "import":
        class Hold(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path, target_=None):
                if name == target:
                    sys.meta_path.remove(self)
                    wait()
                return None
        sys.meta_path.insert(0, Hold())
    else:
        module, name = target.split(":")
        class Patch(importlib.abc.MetaPathFinder):
            def find_spec(self, fullname, path, target_=None):
                if fullname != module:
                    return None
                sys.meta_path.remove(self)
                spec = importlib.util.find_spec(fullname)
                loader = spec.loader
                class Loader(importlib.abc.Loader):
                    def create_module(self, spec_):
                        return loader.create_module(spec_)
                    def exec_module(self, mod):
                        loader.exec_module(mod)
                        setattr(mod, name, lambda *a, **k: wait())
                spec.loader = Loader()
                return spec
        import importlib.util
        sys.meta_path.insert(0, Patch())
    sys.argv = ["deto", *args]
    from deto_lammps.console import entry
    sys.exit(entry())
""")


@pytest.mark.parametrize("mode,target", [
    ("import", "deto_lammps.runtime.threads"),      # console.entry, before the command line
    ("import", "deto_lammps.cli.dispatch"),         # console.entry: the command line's own imports
    ("import", "numpy"),                            # the case and problem modules load it
    ("call", "deto_lammps.setup.problem:build_problem"),  # run: building the problem, before it listens
    ("import", "deto_lammps.optim.run"),            # run: the run's modules, before it listens
])
def test_ctrl_c_before_the_run_listens_is_one_line(tmp_path, mode, target):
    (tmp_path / "beam.toml").write_text(beam_toml(12, 5, name="beam"))
    proc = subprocess.Popen([sys.executable, "-c", DRIVER, mode, target, "run", str(tmp_path / "beam.toml"),
                             "--out", str(tmp_path / "run"), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    assert proc.stdout.readline() == "HELD\n", proc.communicate()[1]
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert "Traceback" not in err, err
    assert proc.returncode == 130, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert lines == ["deto: interrupted (SIGINT) before a design iteration began; no run folder was changed"], err
    assert not (tmp_path / "run").exists()


def test_a_ctrl_c_outside_a_run_does_not_claim_no_folder_changed(monkeypatch, capsys):
    """deto export / sweep / plot may have written files when the Ctrl-C came."""
    from deto_lammps.runtime import early_signals

    monkeypatch.setattr(sys, "argv", ["deto", "export", "runs/ss"])
    handler = signal.getsignal(signal.SIGINT)
    try:
        assert early_signals.interrupted() == 130
    finally:  # it ignores a second Ctrl-C while it reports
        signal.signal(signal.SIGINT, handler)
    assert capsys.readouterr().err == "deto: interrupted (SIGINT) during deto export\n"
