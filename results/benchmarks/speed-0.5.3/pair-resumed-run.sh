#!/bin/bash
# Resume the same 0.5.1 TwoDoorKey PPO batch (3 seeds, checkpoint at iteration 380) with two checkouts at once
# (each beside the other) until both pass iteration N; then stop both.
OLD=$1; NEW=$2; N=${3:-480}; D=/work/pairR
S='ihac sweep --grid table1 --set llm_backend=oracle --batch-seeds 3 --only seed=0-2 --only env=TwoDoorKey --only method=ppo'
(cd $OLD && PYTHONPATH=$OLD exec $S --sweep-dir $D/old > $D/old.log 2>&1) &
A=$!
(cd $NEW && PYTHONPATH=$NEW exec $S --sweep-dir $D/new > $D/new.log 2>&1) &
B=$!
date > $D/start
reached() { for s in 0 1 2; do f=$D/$1/env=TwoDoorKey-method=ppo-seed=$s/metrics.csv; last=$(tail -1 $f | cut -d, -f1); [ "$last" -ge $N ] 2>/dev/null || return 1; done; }
until reached old && reached new; do sleep 5; done
kill $A $B; pkill -f "sweep-dir $D/"; date > $D/end
