import subprocess
import sys
import time


def test_help_lists_commands_and_is_fast():
    t = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "adapt", "--help"], capture_output=True, text=True)
    assert out.returncode == 0
    for name in ("demo", "adapt", "mesh", "simulate", "click", "prototype", "batch"):
        assert name in out.stdout
    assert time.perf_counter() - t < 10  # sanity only; real start-up figures live in benchmarks/


def test_cli_imports_no_heavy_modules():
    code = (
        "import sys; from adapt.cli import build_parser; build_parser();"
        "heavy=[m for m in ('numpy','scipy','trimesh','cv2','OpenImageIO','embreex') if m in sys.modules];"
        "print(','.join(heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
