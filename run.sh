#!/usr/bin/env bash
# One entry point for users, developers and CI.
#   ./run.sh demo [ARGS]   install (idempotent) and run `fedetr demo`
#   ./run.sh test [ARGS]   install with test extras and run the test suite
#   ./run.sh ANY [ARGS]    install and run `fedetr ANY ...`
# The environment lives in .venv (created with uv, which installs torch's ~5 GB of wheels
# several times faster than pip). Set FEDETR_VENV to put it elsewhere, and FEDETR_RESOLUTION=lowest-direct
# to install the lowest versions pyproject.toml allows (CI tests those too, in .venv-lowest).
set -euo pipefail
cd "$(dirname "$0")"
VENV="${FEDETR_VENV:-.venv}"
if ! command -v uv >/dev/null 2>&1; then
    python3 -m pip install --quiet --user uv || python3 -m pip install --quiet uv
    export PATH="$HOME/.local/bin:$PATH"
fi
[ -x "$VENV/bin/python" ] || uv venv --quiet --python ">=3.10" "$VENV"
stamp="$VENV/.fedetr-install-stamp"
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
    # --compile-bytecode: uv writes no .pyc files by default, and where PYTHONDONTWRITEBYTECODE is
    # set (as on this project's machines) Python would then compile ~500 modules from source at every start
    # (several seconds per process on 2 cores)
    uv pip install --quiet --compile-bytecode --python "$VENV/bin/python" ${FEDETR_RESOLUTION:+--resolution "$FEDETR_RESOLUTION"} \
        -e ".[test,xfeat,onnx]"
    touch "$stamp"
fi
"$VENV/bin/python" -m compileall -q src >/dev/null  # the editable package itself (only what changed)
cmd="${1:-demo}"; shift || true
if [ "$cmd" = test ]; then
    exec "$VENV/bin/python" -m pytest -n 2 -q "$@"
fi
exec "$VENV/bin/fedetr" "$cmd" "$@"
