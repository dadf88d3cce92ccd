#!/usr/bin/env bash
# The reference runs of docs/results.md, stage by stage: the data, all four variants trained on
# the same data for the same steps, their Table I and Table II, the checkpoint we ship.
#
#   bench/reference/recipe.sh data            # train 10,000 (TRAIN_N=...) / val 100 / test 500
#                                             # (and sets of 10,000 more for REFIT_N > TRAIN_N)
#   bench/reference/recipe.sh train           # the four variants at once, one thread each
#                                             # (training seed SEED=0; the data's seeds stay)
#   bench/reference/recipe.sh train --resume  # continue them (add steps with STEPS=...)
#   bench/reference/recipe.sh seeds           # TC-GRCNN(SR) with seeds 0, 1, 2 (SEED_STEPS)
#   bench/reference/recipe.sh eval            # Table I  -> $REF/table1{,_gt}.{json,md}
#   bench/reference/recipe.sh sim             # Table II -> $REF/table2.{json,md}
#   bench/reference/recipe.sh refit           # each run's pair terms fitted again -> refit.pt
#   bench/reference/recipe.sh ship            # the best variant -> datasets/checkpoints/
#
# Seeds: training 10000, validation 20000 (and 22000, val_fit: the 2,000 samples the refit
# stops on), test 30000; the refit's samples beyond the training set 11000, 12000, ... (sets of
# 10,000, data/more-SEED). tcgen derives every sample from (job seed, scene index), so the sets
# share no sample; the test set is the paper's 500 samples of 3 to 6 parts (tcgen's default
# --parts 3-6).
set -euo pipefail
cd "$(dirname "$0")/../.."
BIN=${BIN:-.venv/bin}
REF=${REF:-runs/reference}
# the third edition's: 6,000 steps on 10,000 samples (the second edition's were 2,000 samples,
# trained to 2,000 steps and resumed to 4,000 and 6,000); tcgen derives every sample from (job
# seed, scene index), so a smaller TRAIN_N gives the first samples of the larger set
STEPS=${STEPS:-6000}
TRAIN_N=${TRAIN_N:-10000}
# the samples the refit records: the training set's, then sets of 10,000 more (`data` makes
# them) where REFIT_N is larger; the issue-13 recipe is STEPS=4000 REFIT_N=60000 REFIT_EPOCHS=50
# REFIT_KEEP=0.9, 1.8 CPU-hours on a 2-core machine (docs/model.md, "The recipe timed on one
# machine")
REFIT_N=${REFIT_N:-10000}
# the fit keeps its epoch of the best validation ATS-T(REFIT_KEEP); 0, ATS
REFIT_KEEP=${REFIT_KEEP:-0}
MORE_SETS=$(((REFIT_N - TRAIN_N + 9999) / 10000))
if [ "$MORE_SETS" -gt 9 ]; then
    # seeds 20000 and up are the validation and test sets'
    echo "REFIT_N=$REFIT_N: at most 9 sets of 10,000 beyond the training set's" >&2
    exit 2
fi
MORE_SEEDS=$(seq 11000 1000 $((10000 + 1000 * MORE_SETS)))
VARIANTS=${VARIANTS:-"tc-rcnn-or tc-rcnn-sr tc-grcnn-or tc-grcnn-sr"}
# the variants' training seed: the model's initial weights and the order of its samples
SEED=${SEED:-0}
# the seed study trains TC-GRCNN(SR) anew with each seed for SEED_STEPS, shorter than the
# variants' runs on a 2-core machine; seed 0 is trained again so that all three stop alike
SEEDS=${SEEDS:-"0 1 2"}
SEED_STEPS=${SEED_STEPS:-1500}
GEN=(--resolution 320x240 --noise kinect --workers "${WORKERS:-2}" --quiet)
# AdamW with a cosine schedule rather than the paper's constant SGD (momentum 0.9, lr 0.001):
# from scratch and with 1/60 of the paper's 120,000 steps it learns faster (docs/model.md).
# The pairs' size and family terms are on by default since 2026-12-23; the second and third
# editions were trained without them: pass --no-pair-size --no-pair-family to train or seeds to
# make their runs again
TRAIN=(--preset small --steps "$STEPS" --batch-size 4 --optimizer adamw --lr 0.001
       --schedule cosine --warmup 200 --val "$REF/data/val" --val-every 1000 --val-samples 100
       --ckpt-every 250 --log-every 50 --no-progress)

# the background jobs started last, each waited for: the stage fails where one of them did (its
# log says why), which a bare `wait` would not tell
wait_all() {
    local rc=0 pid
    for pid in $(jobs -p); do wait "$pid" || rc=$?; done
    return "$rc"
}

stage=${1:?usage: recipe.sh data|train|seeds|eval|sim|refit|ship [--resume]}
shift
case "$stage" in
data)
    "$BIN/tcgen" shard --n "$TRAIN_N" --seed 10000 --out "$REF/data/train" "${GEN[@]}"
    "$BIN/tcgen" shard --n 100 --seed 20000 --out "$REF/data/val" "${GEN[@]}"
    "$BIN/tcgen" shard --n 500 --seed 30000 --out "$REF/data/test" "${GEN[@]}"
    "$BIN/tcgen" shard --n 2000 --seed 22000 --out "$REF/data/val_fit" "${GEN[@]}"
    for s in $MORE_SEEDS; do
        "$BIN/tcgen" shard --n 10000 --seed "$s" --out "$REF/data/more-$s" "${GEN[@]}"
    done
    ;;
train)
    # four runs at once on one thread each: on 2 cores every run gets the same share of the
    # machine, and the four finish together
    for v in $VARIANTS; do
        OMP_NUM_THREADS=1 "$BIN/tcmodel" train --shards "$REF/data/train" --out "$REF/$v" \
            --variant "$v" --seed "$SEED" "${TRAIN[@]}" "$@" > "$REF/$v.log" 2>&1 &
    done
    wait_all
    ;;
seeds)
    # the spread between seeds that the ablation's differences are read against
    for s in $SEEDS; do
        OMP_NUM_THREADS=1 "$BIN/tcmodel" train --shards "$REF/data/train" \
            --out "$REF/tc-grcnn-sr-seed$s" --variant tc-grcnn-sr --seed "$s" "${TRAIN[@]}" \
            --steps "$SEED_STEPS" "$@" > "$REF/tc-grcnn-sr-seed$s.log" 2>&1 &
    done
    wait_all
    ;;
eval)
    # Table I on the model's own boxes and on the labels' (pair choice and geometry alone),
    # and the seed study's runs the same two ways
    ckpts=()
    for v in $VARIANTS; do ckpts+=("$REF/$v/last.pt"); done
    seeds=()
    for s in $SEEDS; do seeds+=("$REF/tc-grcnn-sr-seed$s/last.pt"); done
    # the seeds stage not run (or SEEDS=""): no seed study
    [ ${#seeds[@]} -gt 0 ] && [ -f "${seeds[-1]}" ] || seeds=()
    for gt in "" _gt; do
        flag=()
        [ -n "$gt" ] && flag=(--gt-boxes)
        OMP_NUM_THREADS=1 "$BIN/tcmodel" eval --shards "$REF/data/test" --ckpt "${ckpts[@]}" \
            --out "$REF/table1$gt.json" "${flag[@]}"
        [ ${#seeds[@]} -eq 0 ] || OMP_NUM_THREADS=1 "$BIN/tcmodel" eval \
            --shards "$REF/data/test" --ckpt "${seeds[@]}" --out "$REF/seeds$gt.json" "${flag[@]}"
    done
    ;;
sim)
    # Table II, the oracle and every run, the seed study's included
    args=(--oracle)
    for v in $VARIANTS; do args+=(--ckpt "$REF/$v/last.pt"); done
    for s in $SEEDS; do
        if [ -f "$REF/tc-grcnn-sr-seed$s/last.pt" ]; then
            args+=(--ckpt "$REF/tc-grcnn-sr-seed$s/last.pt")
        fi
    done
    OMP_NUM_THREADS=1 "$BIN/tcrobot" sim "${args[@]}" --shards "$REF/data/test" \
        --out "$REF/table2.json" --workers "${WORKERS:-2}" --pictures "$REF/built"
    ;;
refit)
    # each run's pairs' size and family terms fitted again on its outputs of REFIT_N training
    # samples, early-stopped on the 2,000 of data/val_fit: a whole-model run underfits them
    # (docs/model.md, "Fitting the pair terms again"); the runs at once, one thread each
    shards=("$REF/data/train")
    for s in $MORE_SEEDS; do shards+=("$REF/data/more-$s"); done
    for v in $VARIANTS; do
        OMP_NUM_THREADS=1 "$BIN/tcmodel" refit --ckpt "$REF/$v/last.pt" --shards "${shards[@]}" \
            --val "$REF/data/val_fit" --out "$REF/$v/refit.pt" --samples "$REFIT_N" \
            --epochs "${REFIT_EPOCHS:-35}" --keep-above "$REFIT_KEEP" --no-progress \
            > "$REF/$v.refit.log" 2>&1 &
    done
    wait_all
    ;;
ship)
    # the exported file itself (float16 weights) is what eval.json scores
    out=datasets/checkpoints/default
    "$BIN/tcmodel" export --ckpt "$REF/${BEST:-tc-grcnn-sr}/last.pt" --out "$out/model.pt"
    cp "$REF/${BEST:-tc-grcnn-sr}/curves.png" "$out/curves.png"
    OMP_NUM_THREADS=1 "$BIN/tcmodel" eval --shards "$REF/data/test" --ckpt "$out/model.pt" \
        --out "$out/eval.json"
    ;;
*)
    echo "unknown stage $stage" >&2
    exit 2
    ;;
esac
