#!/usr/bin/env bash
# The GPU check in one command (docs/gpu.md): installs the wheels tools/gather_gpu_wheels.py
# gathered (gpu_wheels/), then runs each part of tools/gpu_check.py under its own timeout and
# prints one JSON line per part and a summary line, also appended to $WORK/gpu_check.jsonl
# and, where $OUT is set, to $OUT/gpu_check.jsonl (with the parts' logs in $OUT).
#
#   bash tools/gpu_check.sh          # on a GPU machine: the real sizes (about 5 minutes)
#   bash tools/gpu_check.sh --cpu    # anywhere: the same parts at tiny sizes on the CPU
#
# PYTHON: the interpreter (default: .venv/bin/python if there, else python3, which on the GPU
# machines holds CUDA torch and lightning). GPU_CHECK_DIR: the work folder (default: a new one
# under /tmp). GPU_CHECK_BUDGET_S: the seconds all parts may take together (default 540 on a
# GPU, so that the summary comes before a 10-minute limit; 840 with --cpu); a part gets at most
# what is left (the test of --cpu waits 870 s). GPU_CHECK_PARTS: the parts to run, comma-separated
# (default: all; install always runs; load and resume read train's run, so a selection with
# them names train too): a second visit runs only what the first one left failed. Exit status:
# 0 when every selected part is ok, 1 otherwise, 2 for a bad argument.
set -uo pipefail
cd "$(dirname "$0")/.."
REPO=$PWD

MODE=gpu
for arg in "$@"; do
    case "$arg" in
        --cpu) MODE=cpu ;;
        *) echo "gpu_check.sh: unknown argument '$arg'; the choices are --cpu (or none)" >&2; exit 2 ;;
    esac
done

if [[ -n "${PYTHON:-}" ]]; then PY=$PYTHON
elif [[ -x .venv/bin/python ]]; then PY=$REPO/.venv/bin/python
else PY=python3
fi

export MUJOCO_GL=${MUJOCO_GL:-egl}
export PYTHONUNBUFFERED=1
if [[ $MODE == gpu ]]; then
    # NVIDIA's EGL where the image keeps its vendor file outside glvnd's default folders
    nvidia_egl=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json
    if [[ -z "${__EGL_VENDOR_LIBRARY_FILENAMES:-}" && -f $nvidia_egl ]] \
        && ! compgen -G "/usr/share/glvnd/egl_vendor.d/*nvidia*" >/dev/null; then
        export __EGL_VENDOR_LIBRARY_FILENAMES=$nvidia_egl
    fi
    BUDGET=${GPU_CHECK_BUDGET_S:-540}
    TIMEOUTS=(install=90 device=60 render=60 update=150 syncs=120 train=240 load=60 resume=120 exact_resume=240)
else
    # tiny sizes: each part takes seconds to a minute on an idle CPU; the limits only catch hangs
    BUDGET=${GPU_CHECK_BUDGET_S:-840}
    TIMEOUTS=(install=300 device=300 render=300 update=300 syncs=300 train=300 load=300 resume=300 exact_resume=300)
fi
ALL_PARTS=("${TIMEOUTS[@]%%=*}")  # the check's order
CHOICES=$(IFS=,; echo "${ALL_PARTS[*]}")
WANTED=${GPU_CHECK_PARTS:-$CHOICES}
if ! [[ $WANTED =~ ^[a-z_]+(,[a-z_]+)*$ ]]; then
    echo "gpu_check.sh: GPU_CHECK_PARTS=${WANTED@Q} is not a comma-separated list of parts; the choices are $CHOICES" >&2
    exit 2
fi
IFS=, read -ra ASKED <<<"$WANTED"
for part in "${ASKED[@]}"; do
    if [[ ",$CHOICES," != *",$part,"* ]]; then
        echo "gpu_check.sh: unknown part '$part' in GPU_CHECK_PARTS; the choices are $CHOICES" >&2
        exit 2
    fi
done
SELECTED=()  # the check's order, each part once; install always (the others import its wheels)
for part in "${ALL_PARTS[@]}"; do
    [[ $part == install || ",$WANTED," == *",$part,"* ]] && SELECTED+=("$part")
done
PARTS_ARG=$(IFS=,; echo "${SELECTED[*]}")

WORK=${GPU_CHECK_DIR:-$(mktemp -d /tmp/gpu_check.XXXXXX)}
mkdir -p "$WORK"
WORK=$(cd "$WORK" && pwd)
SITE=$WORK/site  # the installed wheels
rm -f "$WORK/gpu_check.jsonl"
export PYTHONPATH="$SITE:$REPO/src${PYTHONPATH:+:$PYTHONPATH}"
START=$SECONDS

emit() {  # a JSON line: to stdout and the line files
    echo "$1"
    echo "$1" >>"$WORK/gpu_check.jsonl"
    if [[ -n "${OUT:-}" ]]; then echo "$1" >>"$OUT/gpu_check.jsonl"; fi
}

save_logs() {  # after every part, so that a command killed at its limit still brings them back
    if [[ -n "${OUT:-}" ]]; then
        tar -czf "$OUT/gpu_check_logs.partial.tar.gz" -C "$WORK" --exclude=site --exclude='*/checkpoints' . 2>/dev/null \
            && mv -f "$OUT/gpu_check_logs.partial.tar.gz" "$OUT/gpu_check_logs.tar.gz"  # never a half-written one
    fi
}

for entry in "${TIMEOUTS[@]}"; do
    part=${entry%%=*} limit=${entry#*=}
    [[ ",$PARTS_ARG," == *",$part,"* ]] || continue
    left=$((BUDGET - (SECONDS - START) - 10))  # 10 s kept for the summary
    if ((left < 15)); then
        emit "$("$PY" tools/gpu_check.py --work "$WORK" --failed "$part" --error "not run: the check's ${BUDGET} s budget is spent")"
        continue
    fi
    ((limit > left)) && limit=$left
    hide=()  # the load part proves a checkpoint loads where no GPU is
    [[ $part == load ]] && hide=(env CUDA_VISIBLE_DEVICES=)
    rm -f "$WORK/$part.json"
    timeout -k 10 "$limit" "${hide[@]}" "$PY" tools/gpu_check.py "$part" --mode "$MODE" --work "$WORK" \
        --site "$SITE" >"$WORK/$part.log" 2>&1
    status=$?
    if [[ -s "$WORK/$part.json" ]]; then
        emit "$(cat "$WORK/$part.json")"
    else
        if ((status == 124 || status == 137)); then why="timed out after ${limit} s"
        else why="exited with status $status: $(grep -v '^\s*$' "$WORK/$part.log" | tail -n 1)"
        fi
        emit "$("$PY" tools/gpu_check.py --work "$WORK" --failed "$part" --error "$why")"
    fi
    save_logs
done

summary=$("$PY" tools/gpu_check.py --work "$WORK" --mode "$MODE" --summary --parts "$PARTS_ARG")
emit "$summary"
save_logs
[[ $summary == *'"part": "summary", "ok": true'* ]]
