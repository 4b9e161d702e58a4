"""Makes the managed PyTorch venv importable for the build of torch-sys.

`.cargo/config.toml` puts this folder on PYTHONPATH for every process cargo starts, so the
`python3 -c "import torch ..."` that torch-sys runs under LIBTORCH_USE_PYTORCH=1 finds the
venv that `scripts/setup-venv.sh` made (default ~/.cache/protosac/torch-2.13.0, or
$PROTOSAC_VENV), without anyone exporting a path by hand.
"""
import os
import site
import sys

_venv = os.environ.get("PROTOSAC_VENV") or os.path.expanduser("~/.cache/protosac/torch-2.13.0")
_site = os.path.join(_venv, "lib", f"python{sys.version_info[0]}.{sys.version_info[1]}", "site-packages")
if os.path.isdir(_site):
    site.addsitedir(_site)
elif os.environ.get("PROTOSAC_QUIET_SHIM") is None:
    sys.stderr.write(
        f"protosac: PyTorch venv not found at {_venv}; run `make setup` (scripts/setup-venv.sh)\n"
    )
