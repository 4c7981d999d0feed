#!/usr/bin/env bash
# Set up the project on a fresh machine: a virtual environment in .venv with the
# project (editable) and its test extras, BLASFEO's AVX2 build where the CPU
# runs it, and the default expert's compiled plan functions. Safe to run again; it
# only installs and compiles what is missing. TORCH_SPEC picks the torch build
# (default torch==2.13.0).
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    "$PYTHON" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q "${TORCH_SPEC:-torch==2.13.0}" -e ".[test]"
# BLASFEO's AVX2 build for the expert's solvers (labeler/kernels.py), where the CPU runs it. Without it the
# default expert runs on CasADi's own BLASFEO, and the experts that ask for it are refused, saying how to
# install it.
if .venv/bin/python -c "import sys; from labeler.kernels import cpu_supports; sys.exit(0 if cpu_supports() else 3)"; then
    [ -e "$(.venv/bin/python -c 'from labeler.kernels import library_path; print(library_path())')" ] \
        || .venv/bin/labyrinth kernels --install \
        || echo "setup: BLASFEO's AVX2 build was not installed (see above); \`labyrinth kernels --install\` later" >&2
else
    [ $? -eq 3 ] || exit 1  # not a CPU without AVX2: the check itself failed
fi
# The default expert's plan functions, compiled once per machine (about 45 s on 2 cores) so that a first run's
# labellers do not wait for the compiler; without a compiler the expert runs on CasADi's virtual machine.
.venv/bin/labyrinth kernels --compile
