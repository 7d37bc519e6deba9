# Thin calls of each stage's command-line entry. Every target depends on `setup`,
# so a fresh clone needs no manual step. Override paths on the command line, e.g.
#   make segment MOCAP=path/to/captures DATA=/scratch/tt
SHELL := /bin/bash
PYTHON ?= python3.11
VENV ?= .venv
PY := $(VENV)/bin/python
# The CPU build of torch on this disk; GPU users: make setup TORCH_SPEC='torch==2.13.0 --index-url ...'
TORCH_SPEC ?= torch==2.13.0
DATA ?= data
SEED ?= 0
SAMPLE_MOCAP := $(DATA)/sample/mocap
MOCAP ?= $(SAMPLE_MOCAP)
export TT_DATA := $(abspath $(DATA))

STAMP := $(VENV)/.setup-done

.PHONY: help setup test fixtures sample-mocap demo segment retarget annotate ball-cases render \
        train-skills eval-skills train-strategy eval-strategy match-video view bench clean

help:
	@echo "make demo      set up and run every built stage on the built-in sample data"
	@echo "make test      set up and run the test suite"
	@echo "make fixtures  write the synthetic sample captures to $(MOCAP)"
	@echo "see README.md for every target, its inputs and outputs"

setup: $(STAMP)

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null || { echo "error: $(PYTHON) not found (this project needs Python 3.11; set PYTHON=...)"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet $(TORCH_SPEC)
	$(PY) -m pip install --quiet -e ".[test]"
	@touch $@

test: setup
	$(PY) -m pytest -q

fixtures: setup
	$(PY) -m pipeline.fixtures --out $(SAMPLE_MOCAP) --seed $(SEED)

# The built-in sample is made on first use; a user's MOCAP folder is never written to.
sample-mocap: setup
	@if [ "$(MOCAP)" = "$(SAMPLE_MOCAP)" ] && [ ! -e "$(SAMPLE_MOCAP)/mocap_manifest.json" ]; then $(MAKE) --no-print-directory fixtures; fi

LABELS ?=
# Exit 1 (some files refused, each named on stderr) must not stop `make segment retarget`:
# the good files go on to be retargeted.
segment: sample-mocap
	$(PY) -m pipeline.mocap.segment --mocap $(MOCAP) --out $(DATA)/segments $(if $(LABELS),--labels $(LABELS)) \
	    || [ $$? -eq 1 ]

# Needs `make segment` first (its clips/ and segment lists); FPS is the training rate.
FPS ?= 30
MAP ?=
# WHOLE=no-strokes (or all): clips without strokes are retargeted whole to motions/whole/<clip>.bvh
WHOLE ?= none
# JOBS=2: strokes solved in that many processes (the same motions)
JOBS ?= 1
# BODY_SCALE=chains: the capture scaled segment by segment to the humanoid's lengths (default: legs)
BODY_SCALE ?= legs
# SOLVE=capture: the capture's trunk, shoulder and hip points tracked as they are (default: default)
SOLVE ?= default
retarget: setup
	@test -e $(DATA)/segments/summary.json || $(MAKE) --no-print-directory segment
	$(PY) -m pipeline.mocap.retarget --segments $(DATA)/segments --out $(DATA)/motions --fps $(FPS) --whole $(WHOLE) --jobs $(JOBS) --body-scale $(BODY_SCALE) --solve $(SOLVE) $(foreach m,$(MAP),--map $(m))
# VIDEO: one or more broadcast videos (empty: the built-in sample clip, generated on first use);
# CORRECTIONS: a CSV of manual labels that win over the automatic ones.
VIDEO ?=
CORRECTIONS ?=
annotate: setup
	$(PY) -m pipeline.video_annotation.annotate $(foreach v,$(VIDEO),--video $(v)) --out $(DATA)/demos $(if $(CORRECTIONS),--corrections $(CORRECTIONS)) --seed $(SEED)
# BALL_LOGS: a log file, a folder of logs or a parsed ball_events .json; empty = the synthetic sample.
BALL_LOGS ?=
ball-cases: setup
	$(PY) -m pipeline.ball_tracking.cases $(if $(BALL_LOGS),--logs $(BALL_LOGS)) --out $(DATA)/eval_cases --seed $(SEED)

# A short MP4 of the sim world (the humanoids hold their pose while balls are launched).
render: setup
	$(PY) -m world.rollout_video --out $(DATA)/reports/sim_preview.mp4

# Benchmarks print their own figures and how they were measured (minutes, not tests).
bench: setup
	$(PY) bench/bench_sim.py
	$(PY) bench/bench_mocap.py
	$(PY) bench/bench_retarget.py
# Held-out discriminators, imitation policies, ball control per skill, then the mixer.
SKILLS_CONFIG ?= configs/skills_tiny.yaml
train-skills: setup
	@test -e $(DATA)/motions/motion_library.json || $(MAKE) --no-print-directory retarget
	$(PY) -m training.skills.train --config $(SKILLS_CONFIG) --motions $(DATA)/motions/motion_library.json --out $(DATA)/checkpoints/skills --seed $(SEED)
# Table 1 shape: ASE / ET-like / Ours rows of the skill controllers on random launches and the ball-log cases.
EPISODES ?=
MAX_HITS ?=
eval-skills: setup
	@test -e $(DATA)/checkpoints/skills/resolved_config.yaml || $(MAKE) --no-print-directory train-skills
	@test -e $(DATA)/eval_cases/eval_cases.json || $(MAKE) --no-print-directory ball-cases
	$(PY) -m training.skills.eval --skills $(DATA)/checkpoints/skills --cases $(DATA)/eval_cases/eval_cases.json --out $(DATA)/reports/skills --seed $(SEED) $(if $(EPISODES),--episodes $(EPISODES)) $(if $(MAX_HITS),--max-hits $(MAX_HITS))
# Strategy: trained on the stroke model; evaluated there and, when skill controllers
# exist ($(SKILLS)), also in the full physics, plus a match video.
STRATEGY_CONFIG ?= configs/strategy_tiny.yaml
SKILLS ?= $(DATA)/checkpoints/skills
PHYSICS_POINTS ?= 16
# PHYSICS_CELLS: the runs evaluated in physics (e.g. competition_vs_random); empty: all of them
PHYSICS_CELLS ?=
# STROKE_MODEL=physics: fit the stroke model on rollouts of $(SKILLS)'s controllers (else the skill prior).
# DEMOS=file: demonstrations to clone (e.g. $(DATA)/demos/demonstrations.json from annotate); empty: synthetic.
# PLAYERS: the physical players of the stroke model's rollouts, the full-physics tables and the match
# video: interception (planned strokes, no checkpoints; the default: they return balls) or ours (the
# trained controllers of SKILLS); PLAYERS=none: eval-strategy on the stroke model only.
STROKE_MODEL ?= prior
DEMOS ?=
PLAYERS ?= interception
STRATEGY_PLAYER_FLAGS = --players $(PLAYERS) $(if $(filter ours,$(PLAYERS)),--skills $(SKILLS))
train-strategy: setup
	$(if $(filter physics,$(STROKE_MODEL)),$(if $(filter ours,$(PLAYERS)),@test -e $(SKILLS)/resolved_config.yaml || $(MAKE) --no-print-directory train-skills))
	$(PY) -m training.strategy.train --config $(STRATEGY_CONFIG) --out $(DATA)/checkpoints/strategy $(if $(filter physics,$(STROKE_MODEL)),$(STRATEGY_PLAYER_FLAGS)) $(if $(DEMOS),--demos $(DEMOS))
eval-strategy: setup
	@test -e $(DATA)/checkpoints/strategy/run.json || $(MAKE) --no-print-directory train-strategy
	@test "$(PLAYERS)" != ours || test -e $(SKILLS)/resolved_config.yaml || $(MAKE) --no-print-directory train-skills
	$(PY) -m training.strategy.eval --run $(DATA)/checkpoints/strategy --out $(DATA)/reports/strategy \
		$(if $(filter none,$(PLAYERS)),,--players $(PLAYERS) $(if $(filter ours,$(PLAYERS)),--physics-skills $(SKILLS)) --physics-points $(PHYSICS_POINTS) $(if $(PHYSICS_CELLS),--physics-cells $(PHYSICS_CELLS)))
# MATCH_MODE: competition or cooperation (the agent's strategy); MATCH_OPPONENT: random, video or self
MATCH_MODE ?= competition
MATCH_OPPONENT ?= random
MATCH_POINTS ?= 3
# MATCH_MIN_ROUNDS: show points of at least that many rounds, the first found among MATCH_TRIES played unrendered
MATCH_MIN_ROUNDS ?= 0
MATCH_TRIES ?= 12
match-video: setup
	@test -e $(DATA)/checkpoints/strategy/run.json || $(MAKE) --no-print-directory train-strategy
	@test "$(PLAYERS)" != ours || test -e $(SKILLS)/resolved_config.yaml || $(MAKE) --no-print-directory train-skills
	$(PY) -m training.strategy.match_video --run $(DATA)/checkpoints/strategy --players $(PLAYERS) $(if $(filter ours,$(PLAYERS)),--skills $(SKILLS)) --out $(DATA)/reports/strategy/match.mp4 --seed $(SEED) \
		--mode $(MATCH_MODE) --opponent $(MATCH_OPPONENT) --points $(MATCH_POINTS) --min-rounds $(MATCH_MIN_ROUNDS) --tries $(MATCH_TRIES)

# The browser viewer (docs/viewer.md): replays DATA's artifacts, live play against the agent
# ($(SKILLS)'s controllers when trained, else the default pose). three.js comes from npm once.
PORT ?= 8765
# AGENT: interception (planned strokes, the default), trained (the controllers of SKILLS) or still
AGENT ?= interception
view: setup
	$(PY) -m viewer.assets
	$(PY) -m viewer --data $(DATA) --port $(PORT) --agent $(AGENT) $(if $(filter trained,$(AGENT)),--skills $(SKILLS))

demo: fixtures
	$(PY) -m world.scene --summary --render $(DATA)/sample/scene.png
	$(MAKE) --no-print-directory segment retarget ball-cases annotate render train-skills
# the demo's Table 1: 16 rallies of at most 10 returns per row (the interception player's rallies are long)
	$(MAKE) --no-print-directory eval-skills EPISODES=16 MAX_HITS=10
	$(MAKE) --no-print-directory train-strategy STROKE_MODEL=physics
# the demo's full-physics table: competition vs random op, 8 points per cell (one batch of worlds per cell)
	$(MAKE) --no-print-directory eval-strategy PHYSICS_CELLS=competition_vs_random PHYSICS_POINTS=8
# the demo's match video: the first cooperative rally of at least 5 rounds between two of our agents (of 8 tries)
	$(MAKE) --no-print-directory match-video MATCH_MODE=cooperation MATCH_OPPONENT=self MATCH_POINTS=1 MATCH_MIN_ROUNDS=5 MATCH_TRIES=8
	@echo
	@echo "demo: ran fixtures (sample captures in $(SAMPLE_MOCAP)), the sim world summary, segment ($(DATA)/segments), retarget ($(DATA)/motions), ball-cases ($(DATA)/eval_cases), annotate (the sample broadcast clip to demonstrations: $(DATA)/demos), render ($(DATA)/reports/sim_preview.mp4), train-skills and eval-skills (tiny: $(DATA)/reports/skills), train-strategy (tiny, stroke model fitted on physics rollouts of the interception players), eval-strategy (stroke model, and full physics for competition against random op: $(DATA)/reports/strategy) and match-video (a cooperative rally between two of our agents: $(DATA)/reports/strategy/match.mp4)."

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache
