# Every target creates the virtual environment first (idempotent), so each works on a fresh clone.
VENV ?= .venv
PY := $(VENV)/bin/python
export MUJOCO_GL ?= egl
# setup.cfg's torch pin: no optional extra may replace it
TORCH_PIN := 2.14.1

.PHONY: setup test train baselines lint bench

$(VENV)/.installed: setup.cfg pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install --upgrade pip setuptools wheel
	@# the `ray` extra (collector=ray) only if resolving it keeps the pinned torch; otherwise dev alone
	@out=$$($(PY) -m pip install --dry-run -e '.[dev,ray]' 2>&1); status=$$?; \
	other=$$(echo "$$out" | grep '^Would install' | tr ' ' '\n' | grep '^torch-' | grep -v '^torch-$(TORCH_PIN)$$'); \
	if [ $$status -ne 0 ]; then extras=dev; \
		echo "make setup: not installing the ray extra (collector=ray): it does not resolve: $$(echo "$$out" | tail -1)"; \
	elif [ -n "$$other" ]; then extras=dev; \
		echo "make setup: not installing the ray extra (collector=ray): it would bring $$other, not torch-$(TORCH_PIN)"; \
	else extras=dev,ray; fi; \
	echo "$(PY) -m pip install -e '.[$$extras]'"; $(PY) -m pip install -e ".[$$extras]"
	touch $@

setup: $(VENV)/.installed

# one worker per CPU, each test file whole on one worker (module fixtures such as the Ray cluster stay shared)
TEST_WORKERS ?= auto
test: setup
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile

lint: setup
	$(PY) -m ruff check .

# The main job: train the default pipeline (SAC with both cameras, CPU preset) on part1/pcb1, evaluate it
# on the 7 test cases and write report.md next to the baselines (run `make baselines` first for those).
PIPELINE ?= sac_cpu
SEED ?= 0
train: setup
	$(PY) scripts/train.py pipeline=$(PIPELINE) env.part=part1 seed=$(SEED)

# The four scripted baselines on part1/pcb1 (7 test cases, 100 trials each) and their comparison.
BASELINES_DIR ?= outputs/baselines/part1_pcb1
baselines: setup
	$(PY) scripts/evaluate.py -m policy=straight_down,random_search,spiral_search,pose_servo env.part=part1 \
		env.board=pcb1 eval.trials=100 hydra.sweep.dir=$(BASELINES_DIR)
	$(PY) scripts/report_baselines.py $(BASELINES_DIR)

bench: setup
	$(PY) scripts/bench_env.py --json

# --- Chapter 3 experiments (issue 8): each target runs one experiment start to finish into results/<name>/
# (rerunning resumes unfinished training seeds from their checkpoints). `make readme` regenerates the README
# tables from results/.
EXPERIMENT := $(PY) scripts/run_experiment.py
# Camera seeds trained side by side (3 fit one ~100 min window on 2 cores; 1 finishes seed by seed).
CPU_SEED_JOBS ?= 3
BASELINE_METHODS := straight_down random_search spiral_search pose_servo
.PHONY: results-baselines-thesis results-baselines-realistic results-sac-state-thesis results-sac-state-realistic \
	results-sac-state-ray-thesis \
	results-sac-cpu-thesis results-sac-cpu-realistic results-camera-resolution results-perception-probe results-perception-probe-frozen results-posterior-snr results-occlusion \
	results-ch3-figures readme results-action-sensitivity \
	results-mvdeepmdp-gpoe-thesis results-mvdeepmdp-moe-thesis results-mvdeepmdp-gpoe-stopgrad-thesis \
	results-mvdeepmdp-gpoe-klbalance-thesis results-mvdeepmdp-gpoe-beta-perdim-thesis results-mvdeepmdp-gpoe-beta-perdim-30k-thesis results-mvdeepmdp-moe-klbalance-thesis \
	results-mvdeepmdp-gpoe-klbalance-fixedweights-thesis results-kl-balance-probe results-ch3-aggregate \
	results-mvdeepmdp-diagnostics

results-baselines-thesis: setup
	$(EXPERIMENT) baselines_thesis --methods $(BASELINE_METHODS) -- uncertainty=thesis eval.trials=100
# In `realistic` the searches sit at 0-5 % on TC2/3/6/7, where 100 trials cannot order two cells (issue 8's
# TC3 <= TC2 check read 4 vs 3 %, one trial): they get 300 (trials 0-99 are the 100-trial run's, see
# pipelines/evaluation.trial_seed). The two calls add up to one experiment (run_experiment merges every run).
SEARCH_TRIALS_REALISTIC ?= 300
results-baselines-realistic: setup
	$(EXPERIMENT) baselines_realistic --methods straight_down pose_servo -- uncertainty=realistic eval.trials=100
	$(EXPERIMENT) baselines_realistic --methods random_search spiral_search --jobs 2 -- uncertainty=realistic \
		eval.trials=$(SEARCH_TRIALS_REALISTIC)
results-sac-state-thesis: setup
	$(EXPERIMENT) sac_state_thesis --seeds 0 1 2 --jobs 1 -- pipeline=sac_state uncertainty=thesis
# Issue 11 acceptance: sac_state with Ape-X collection over 2 remote Ray actors (a Ray instance on this machine)
results-sac-state-ray-thesis: setup
	$(EXPERIMENT) sac_state_ray_thesis --seeds 0 --jobs 1 -- pipeline=sac_state collector=ray uncertainty=thesis
results-sac-state-realistic: setup
	$(EXPERIMENT) sac_state_realistic --seeds 0 1 2 --jobs 1 -- pipeline=sac_state uncertainty=realistic
results-sac-cpu-thesis: setup
	$(EXPERIMENT) sac_cpu_thesis --seeds 0 1 2 --jobs $(CPU_SEED_JOBS) -- pipeline=sac_cpu uncertainty=thesis
results-sac-cpu-realistic: setup
	$(EXPERIMENT) sac_cpu_realistic --seeds 0 1 2 --jobs $(CPU_SEED_JOBS) -- pipeline=sac_cpu uncertainty=realistic
# Issue 8's shortfall at 20k env steps (seed 1 was still rising): the same training with a 30k budget, in its own
# experiment. The replay buffer goes into each checkpoint, so a seed resumed on another day continues the same run
# (~1 GB per seed at 30k frames). SAC_LONG_SEEDS picks the seeds.
SAC_LONG_SEEDS ?= 0 1 2
SAC_LONG_STEPS ?= 30000
.PHONY: results-sac-cpu-realistic-30k
results-sac-cpu-realistic-30k: setup
	$(EXPERIMENT) sac_cpu_realistic_30k --seeds $(SAC_LONG_SEEDS) --jobs $(CPU_SEED_JOBS) -- pipeline=sac_cpu \
		uncertainty=realistic train.total_env_steps=$(SAC_LONG_STEPS) train.save_buffer=true
# Issue 8's state-only agent at the cameras' 30k budget, so the vision-vs-state comparison uses equal env steps.
SAC_STATE_LONG_SEEDS ?= 0 1 2
SAC_STATE_SEED_JOBS ?= 3
.PHONY: results-sac-state-realistic-30k
results-sac-state-realistic-30k: setup
	$(EXPERIMENT) sac_state_realistic_30k --seeds $(SAC_STATE_LONG_SEEDS) --jobs $(SAC_STATE_SEED_JOBS) -- \
		pipeline=sac_state uncertainty=realistic train.total_env_steps=$(SAC_LONG_STEPS) train.save_buffer=true
# Issue 9: MVDeepMDP retrained with the thesis-faithful ELBO (no stop-gradient, Algorithm 7 order), and MoE
# after its train/eval input fix; thesis cell, part1/pcb1, one seed each.
results-mvdeepmdp-gpoe-thesis: setup
	$(EXPERIMENT) mvdeepmdp_gpoe_thesis --seeds 0 --jobs 1 -- pipeline=mvdeepmdp_cpu fusion=gpoe uncertainty=thesis
# Control for the gPoE retrain: the same run with the stop-gradient on the next-step posterior (the old default).
results-mvdeepmdp-gpoe-stopgrad-thesis: setup
	$(EXPERIMENT) mvdeepmdp_gpoe_stopgrad_thesis --seeds 0 --jobs 1 -- pipeline=mvdeepmdp_cpu fusion=gpoe \
		ablation=stop_gradient uncertainty=thesis
results-mvdeepmdp-moe-thesis: setup
	$(EXPERIMENT) mvdeepmdp_moe_thesis --seeds 0 --jobs 1 -- pipeline=mvdeepmdp_cpu fusion=moe uncertainty=thesis
# The as-written KL collapses (results/mvdeepmdp_gpoe_thesis_unevaluated); DreamerV2 KL balancing keeps its value
# and trains both arguments, the posterior 1/19 as hard as the prior (alpha 0.95, from the 3k-step probe).
KL_BALANCE ?= 0.95
results-mvdeepmdp-gpoe-klbalance-thesis: setup
	$(EXPERIMENT) mvdeepmdp_gpoe_klbalance_thesis --seeds 0 --jobs 1 -- pipeline=mvdeepmdp_cpu fusion=gpoe \
		uncertainty=thesis loss.kl_balance=$(KL_BALANCE)
results-mvdeepmdp-moe-klbalance-thesis: setup
	$(EXPERIMENT) mvdeepmdp_moe_klbalance_thesis --seeds 0 --jobs 1 -- pipeline=mvdeepmdp_cpu fusion=moe \
		uncertainty=thesis loss.kl_balance=$(KL_BALANCE)
# Test of why gPoE fails under KL balancing (the pose's weight falls to ~0.02-0.09): the same run with the
# next-step posterior's gPoE weights held constant in the joint KL (loss.detach_next_fusion_weights).
results-mvdeepmdp-gpoe-klbalance-fixedweights-thesis: setup
	$(EXPERIMENT) mvdeepmdp_gpoe_klbalance_fixedweights_thesis --seeds 0 --jobs 1 -- pipeline=mvdeepmdp_cpu \
		fusion=gpoe uncertainty=thesis loss.kl_balance=$(KL_BALANCE) loss.detach_next_fusion_weights=true
# The ELBO as written (both arguments of every KL, no balancing, gPoE weights trained by the KL) with beta = 1/128:
# the KL averaged over the 128 latent dimensions instead of summed, which is what `kl_divergence(Normal, Normal)
# .mean()` gives, a common reading of "beta 1". Tests whether the as-written collapse is a matter of the KL's scale.
KL_PER_DIM_BETA ?= 0.0078125
results-mvdeepmdp-gpoe-beta-perdim-thesis: setup
	$(EXPERIMENT) mvdeepmdp_gpoe_beta_perdim_thesis --seeds 0 --jobs 1 -- pipeline=mvdeepmdp_cpu fusion=gpoe \
		uncertainty=thesis loss.beta=$(KL_PER_DIM_BETA)
# The same at 30k env steps (the 20k run was still rising: rolling success 0.28 / 0.44 / 0.46 at 14k / 17.5k / 20k);
# the buffer goes into the checkpoints, so the run resumes across sessions.
results-mvdeepmdp-gpoe-beta-perdim-30k-thesis: setup
	$(EXPERIMENT) mvdeepmdp_gpoe_beta_perdim_30k_thesis --seeds 0 --jobs 1 -- pipeline=mvdeepmdp_cpu fusion=gpoe \
		uncertainty=thesis loss.beta=$(KL_PER_DIM_BETA) train.total_env_steps=$(SAC_LONG_STEPS) train.save_buffer=true
# Training diagnostics (rolling success, KLs, encoder stds, gPoE weights) of every MVDeepMDP result.
results-mvdeepmdp-diagnostics: setup
	for h in results/mvdeepmdp_*/seed*/history.csv; do weights=""; \
		head -1 $$h | grep -q "loss/weight_" && weights="--panel gPoE-weight=loss/weight_*"; \
		$(PY) scripts/plot_history.py $$h $$weights \
		--panel "rolling training success=train/success_rate" --panel "KL [nats]=loss/kl_joint,loss/kl_views" \
		--panel "encoder std=loss/std_*" --out $$(dirname $$h)/diagnostics.png || exit 1; done
# Short probe of the KL's gradient (3000 env steps, no evaluation): as written, balanced 0.8 / 0.95, stop-gradient.
results-kl-balance-probe: setup
	for a in 0.8 0.95; do $(PY) scripts/train.py pipeline=mvdeepmdp_cpu fusion=gpoe uncertainty=thesis \
		loss.kl_balance=$$a train.total_env_steps=3000 train.log_every_env_steps=250 eval.trials=1 \
		'eval.test_cases=[1]' eval.record_video=false progress=false hydra.run.dir=outputs/kl_probe/kl$$a || exit 1; \
		mkdir -p results/kl_balance_probe/kl$$a && cp -r outputs/kl_probe/kl$$a/logs/mvdeepmdp_cpu/scalars/. \
		results/kl_balance_probe/kl$$a/; done
results-camera-resolution: setup
	$(PY) scripts/camera_resolution.py --out results/camera_resolution
# Supervised probe of the realistic cell (issue 10's shortfall): can the camera CNN read the hidden offset, and
# after how many updates? 3000 training-env frames, 6 regressors (the last two: one camera each), ~15 min each on
# one loaded core; --resume keeps the regressors probe.csv already holds.
results-perception-probe: setup
	$(PY) scripts/perception_probe.py --eval-at 100 250 500 1000 1500 --threads 1 --out results/perception_probe --resume \
		--no-progress
# The same frames, a head on the frozen camera encoders of trained ch4 runs (their checkpoints under outputs/, from
# make results-ch4-drq / results-ch4-mvdeepmdp) and on an untrained copy; spread.csv: the untrained camera
# pathway's spread over the frames per spatial-softmax temperature. A few minutes once the frames are cached.
# --resume keeps probe.csv's rows: `make results-perception-probe-frozen PROBE_RUNS=<run dir>` adds one run while
# the others' checkpoints are gone (delete probe.csv to redo every row).
PROBE_RUNS ?= outputs/experiments/drq_cpu_realistic/seed0 outputs/experiments/mvdeepmdp_cpu_realistic/seed0 \
	outputs/experiments/sac_cpu_realistic_ch4/seed0 outputs/experiments/deepmdp_cpu_realistic_l2mm_3updates/seed0 \
	outputs/experiments/mvdeepmdp_cpu_realistic_l2mm_3updates/seed0 outputs/experiments/sac_cpu_realistic_30k/seed1 \
	outputs/experiments/mvdeepmdp_beta_perdim_realistic_l2mm_3updates/seed0 \
	outputs/experiments/deepmdp_detachnext_realistic_l2mm_3updates/seed0 outputs/experiments/drq_cpu_realistic_l2mm_3updates/seed0 \
	outputs/experiments/drq_shift1_realistic_l2mm_3updates/seed0 \
	outputs/experiments/dbc_nobisim_realistic_l2mm_3updates/seed0
results-perception-probe-frozen: setup
	$(PY) scripts/perception_probe.py --variants --frozen $(PROBE_RUNS) --spread-temperatures 1 0.3 0.1 0.03 \
		--eval-at 100 250 500 1000 1500 --threads 1 --out results/perception_probe_frozen --resume --no-progress
# The same frames through trained MVDeepMDP runs' Gaussian encoders: per modality, the spread of the posterior mean
# over the frames against the posterior std that a sample of z_joint adds (posterior_snr.csv). Checkpoints under outputs/;
# --resume keeps the rows of runs not named: `make results-posterior-snr SNR_RUNS=<run dir> SNR_THESIS_RUNS=<run dir>`
# adds one run while the others' checkpoints are gone.
SNR_RUNS ?= outputs/experiments/mvdeepmdp_cpu_realistic/seed0 outputs/experiments/mvdeepmdp_cpu_realistic_l2mm_3updates/seed0 \
	outputs/experiments/mvdeepmdp_naive_realistic_l2mm_3updates/seed0 \
	outputs/experiments/mvdeepmdp_stopgrad_realistic_l2mm_3updates/seed0 \
	outputs/experiments/mvdeepmdp_mean_realistic_l2mm_3updates/seed0 \
	outputs/experiments/mvdeepmdp_gpoe_klbalance_fixedweights_thesis/seed0 \
	outputs/experiments/mvdeepmdp_beta_perdim_realistic_l2mm_3updates/seed0 \
	outputs/experiments/mvdeepmdp_gpoe_beta_perdim_30k_thesis/seed0 outputs/experiments/mvdeepmdp_naive_realistic_ch4/seed0 \
	outputs/experiments/mvdeepmdp_naive_realistic_ch4/seed1
SNR_THESIS_RUNS ?= outputs/experiments/mvdeepmdp_gpoe_klbalance_fixedweights_thesis/seed0 \
	outputs/experiments/mvdeepmdp_cpu_realistic_l2mm_3updates/seed0
results-posterior-snr: setup
	$(PY) scripts/perception_probe.py --variants --posterior-snr $(SNR_RUNS) --threads 1 --out results/posterior_snr \
		--resume --no-progress
	$(PY) scripts/perception_probe.py --variants --posterior-snr $(SNR_THESIS_RUNS) --threads 1 --resume \
		--frames outputs/perception_probe/frames_thesis.npz --out results/posterior_snr_thesis --no-progress -- uncertainty=thesis
# Sensor occlusion (scripts/occlusion_eval.py): trained ch4 runs (checkpoints under outputs/) on their training case,
# TC1, with the cameras, the wrench, both, or the pose held at a reference episode's reset reading, or the cameras
# at each episode's own first frame (cameras_frozen). Resumes. Add runs: OCCLUSION_RUNS="outputs/experiments/<exp>/seed0 ...".
# The committed DrQ row: make results-occlusion OCCLUSION_RUNS=outputs/experiments/drq_cpu_realistic/seed0 \
#   OCCLUSION_CONDITIONS="none cameras"; the MVDeepMDP row: OCCLUSION_RUNS=outputs/experiments/\
#   mvdeepmdp_beta_perdim_realistic_l2mm_3updates/seed0 OCCLUSION_CONDITIONS="none cameras pose"
OCCLUSION_RUNS ?= outputs/experiments/sac_cpu_realistic_ch4/seed0
OCCLUSION_CONDITIONS ?= none cameras cameras_frozen wrench cameras+wrench pose
OCCLUSION_TRIALS ?= 30
results-occlusion: setup
	$(PY) scripts/occlusion_eval.py $(OCCLUSION_RUNS) --conditions $(OCCLUSION_CONDITIONS) --trials $(OCCLUSION_TRIALS) \
		--out results/occlusion --no-progress
# Action sensitivity (scripts/action_sensitivity.py): at every step of SENSITIVITY_TRIALS live TC1 episodes, how far
# each trained run's action moves with the cameras, the wrench or the pose held, against its spread over the
# episodes; a failing policy too (checkpoints under outputs/, any env steps: the probes' partial runs included).
SENSITIVITY_RUNS ?= $(foreach r,sac_cpu_realistic_ch4/seed0 sac_cpu_realistic_30k/seed1 drq_cpu_realistic/seed0 \
	deepmdp_cpu_realistic_l2mm_3updates/seed0 mvdeepmdp_cpu_realistic/seed0 mvdeepmdp_cpu_realistic_3updates/seed0 \
	mvdeepmdp_cpu_realistic_l2mm_3updates/seed0 mvdeepmdp_naive_realistic_l2mm_3updates/seed0 \
	mvdeepmdp_mean_realistic_l2mm_3updates/seed0 mvdeepmdp_stopgrad_realistic_l2mm_3updates/seed0 \
	mvdeepmdp_beta_perdim_realistic_l2mm_3updates/seed0 deepmdp_detachnext_realistic_l2mm_3updates/seed0 \
	drq_cpu_realistic_l2mm_3updates/seed0 pad_cpu_realistic_l2mm_3updates/seed0 \
	dbc_cpu_realistic_l2mm_3updates/seed0 svea_cpu_realistic_l2mm_3updates/seed0 drq_shift1_realistic_l2mm_3updates/seed0 \
	mvdeepmdp_beta_perdim_realistic_l2mm_3updates/seed1 mvdeepmdp_naive_realistic_ch4/seed0 \
	svea_shift1_realistic_l2mm_3updates/seed0 dbc_nobisim_realistic_l2mm_3updates/seed0 \
	mvdeepmdp_naive_realistic_ch4/seed1 svea_noconv_shift1_realistic_l2mm_3updates/seed0 \
	pad_shift1_realistic_l2mm_3updates/seed0 mvdeepmdp_naive_realistic_ch4_30k/seed1 sac_cpu_realistic_ch4/seed1 \
	mvdeepmdp_beta_perdim_realistic_l2mm_3updates/seed2 deepmdp_detachnext_realistic_l2mm_3updates/seed1 pad_cpu_realistic_l2mm_3updates/seed1 \
	drq_cpu_realistic_l2mm_3updates/seed1 svea_cpu_realistic_l2mm_3updates/seed1 sac_cpu_realistic_ch4/seed2 \
	dbc_cpu_realistic_l2mm_3updates/seed1 deepmdp_detachnext_realistic_l2mm_3updates/seed2 dbc_cpu_realistic_l2mm_3updates/seed2 \
	pad_cpu_realistic_l2mm_3updates/seed2 mvdeepmdp_poe_realistic_ch4/seed0 svea_cpu_realistic_l2mm_3updates/seed2 \
	mvdeepmdp_poe_realistic_ch4/seed1 drq_cpu_realistic_l2mm_3updates/seed2 mvdeepmdp_moe_realistic_ch4/seed0 mvdeepmdp_moe_realistic_ch4/seed1 \
	mvdeepmdp_no_reward_realistic_ch4/seed0 mvdeepmdp_moe_realistic_ch4/seed2 \
	mvdeepmdp_poe_realistic_ch4/seed2 mvdeepmdp_naive_realistic_ch4/seed2 mvdeepmdp_no_views_realistic_ch4/seed0 \
	mvdeepmdp_beta_perdim_realistic_ch4_block1/seed0 mvdeepmdp_no_reward_realistic_ch4/seed1 \
	mvdeepmdp_no_joint_gpoe_realistic_ch4/seed0 mvdeepmdp_no_views_realistic_ch4/seed1 mvdeepmdp_concat_realistic_ch4/seed0 \
	mvdeepmdp_symlog_realistic_ch4/seed0 mvdeepmdp_concat_realistic_ch4/seed1 mvdeepmdp_no_joint_gpoe_realistic_ch4/seed1 \
	mvdeepmdp_symlog_realistic_ch4/seed1 svea_cpu_realistic_l2mm_3updates/seed3 pad_cpu_realistic_l2mm_3updates/seed3 \
	dbc_cpu_realistic_l2mm_3updates/seed3,\
	outputs/experiments/$(r))
SENSITIVITY_TRIALS ?= 10
results-action-sensitivity: setup
	$(PY) scripts/action_sensitivity.py $(SENSITIVITY_RUNS) --trials $(SENSITIVITY_TRIALS) --out results/action_sensitivity \
		--no-progress
# Is zero-shot transfer a perception problem? The runs (checkpoints under outputs/) evaluated on Tables 4.1-4.2's
# parts and boards in `realistic` with the hidden placement error and grasp offset removed (sensor noise kept),
# and on their own part1/pcb1 so (the control): where a policy now succeeds, what failed in `realistic` was
# perceiving the error on the new object; where it still fails, the new object itself misleads it. Three runs
# that read their cameras (action sensitivity > 1) and a camera-blind one (DrQ seed 1, 0.00).
# results/placement_probe/<experiment>_<seed>/ (transfer_eval's files; each scenario evaluated once).
PLACEMENT_PROBE_RUNS ?= mvdeepmdp_gpoe_realistic_ch4_30k/seed0 pad_cpu_realistic_l2mm_3updates/seed1 \
	pad_shift1_realistic_l2mm_3updates/seed0 drq_cpu_realistic_l2mm_3updates/seed1
PLACEMENT_PROBE_ENV ?= target_error_mm=0 target_error_deg=0 grasp_noise_mm=0 grasp_noise_deg=0
.PHONY: results-placement-probe
results-placement-probe: setup
	for r in $(PLACEMENT_PROBE_RUNS); do out=results/placement_probe/$$(echo $$r | tr / _); \
		for sc in training_cell robustness transferability; do test -f $$out/$$sc/eval.csv || \
		$(PY) scripts/transfer_eval.py outputs/experiments/$$r --scenarios $$sc --trials $(CH4_SCENARIO_TRIALS) \
		--env $(PLACEMENT_PROBE_ENV) --method "$$r, no placement error" --out $$out --no-progress || exit 1; \
		done; done
	@# the geometry's control: the pose servo (no cameras) on parts 1-7 in the same cell
	test -f results/placement_probe/pose_servo/part7/eval.csv || $(PY) scripts/evaluate.py -m policy=pose_servo \
		uncertainty=realistic env.pixels=false $(addprefix env.,$(PLACEMENT_PROBE_ENV)) \
		env.part=part1,part2,part3,part4,part5,part6,part7 eval.trials=$(CH4_SCENARIO_TRIALS) 'eval.test_cases=[1]' \
		hydra.sweep.dir=results/placement_probe/pose_servo 'hydra.sweep.subdir=$${env.part}' hydra.output_subdir=null
readme: setup
	$(PY) scripts/readme_tables.py
# Fig. 3.12 / 3.14 / 3.15 for one seed of each trained experiment (thesis: TC7 disturbance, z_init 40 mm).
# EXPERIMENTS_FIG: the trained experiments whose run outputs/experiments/<exp>/$(FIG_RUN) (its checkpoint) is drawn.
EXPERIMENTS_FIG ?= sac_cpu_realistic sac_cpu_thesis
FIG_RUN ?= seed0
# Figs. 3.14 / 3.15 start 40 mm above the board (the thesis); FIG_Z_INIT_MM / FIG_DIR draw them from another height.
FIG_Z_INIT_MM ?= 40
FIG_DIR ?= figures
results-ch3-figures: setup
	$(PY) scripts/ch3_figures.py --out results/chapter3/figures --figures 3.12 --search-test-case 3 --no-progress
	for exp in $(EXPERIMENTS_FIG); do \
		$(PY) scripts/ch3_figures.py --out results/$$exp/$(FIG_DIR) --figures 3.14 3.15 \
			--run outputs/experiments/$$exp/$(FIG_RUN) --episodes 100 --test-case 7 --z-init-mm $(FIG_Z_INIT_MM) \
			--no-progress || exit 1; done
# rliable aggregate over seeds x test cases (IQM / mean with 95 % stratified-bootstrap CIs, P(sac_cpu > method)).
# Issue 8's camera agent in `realistic` is the 30k-env-step experiment (sac_cpu_realistic, 20k, is kept as the
# shorter budget); CH3_SAC_CPU_REALISTIC=sac_cpu_realistic reports the 20k runs instead.
CH3_SAC_CPU_REALISTIC ?= sac_cpu_realistic_30k
# The state-only agent at the same 30k budget (sac_state_realistic, 12k, is kept as the shorter one).
CH3_SAC_STATE_REALISTIC ?= sac_state_realistic_30k
results-ch3-aggregate: setup
	$(PY) scripts/aggregate_results.py --experiments baselines_realistic $(CH3_SAC_STATE_REALISTIC) $(CH3_SAC_CPU_REALISTIC) \
		--reference sac_cpu --out results/aggregate_ch3_realistic
	$(PY) scripts/aggregate_results.py --experiments baselines_thesis sac_state_thesis sac_cpu_thesis \
		--reference sac_cpu --out results/aggregate_ch3_thesis
# The chapter-3 report (tables, acceptance checks, Fig. 3.10 / 3.13 plots) from whatever results/ holds.
results-chapter3: setup
	$(PY) scripts/ch3_report.py --results results --out results/chapter3 \
		--experiment sac_cpu_realistic=$(CH3_SAC_CPU_REALISTIC) --experiment sac_state_realistic=$(CH3_SAC_STATE_REALISTIC)
# --- Chapter 4 (issue 10): each method trained on part1/pcb1 in `realistic`, then evaluated, in the same job,
# on the 7 test cases and zero-shot on Tables 4.1-4.3 (robustness, transferability, cross-domain; TC1,
# CH4_SCENARIO_TRIALS trials per part/board: 20, not the thesis' 100, so one run's scenarios take ~20 min), then
# its latents on parts 1-7 kept for Fig. 4.6 (scripts/dump_latents.py, 2 episodes per part), then (seed 0)
# fine-tuned on its 2 worst Table 4.2 parts under 90 % zero-shot, up to 100 episodes each (Fig. 4.3, scripts/adapt.py).
# Every method trains under sac_cpu's protocol (CH4_SAC_PROTOCOL: the chapter-3 disturbance l_xy 2 mm / l_psi 3 deg
# and 3 updates per 10-step rollout), not at the chapter-4 disturbance of the presets (5 mm / 15 deg, §4.2.1): on
# 2 CPU cores and 20k env steps the thesis' protocol trained DrQ to 13 % and MVDeepMDP to 17 % on TC1, SAC's
# protocol DrQ and MVDeepMDP further and SAC to 100 % (the probes' table of results/chapter4/report.md). SAC is the
# chapter-3 sac_cpu run, as the thesis reuses its chapter-3 checkpoint (§4.3). The buffer goes into the checkpoints,
# so a run resumes across sessions. Rerunning a target skips every seed already under results/ and resumes the
# others (CH4_SEEDS picks seeds).
CH4_SEEDS ?= 0 1 2
CH4_JOBS ?= 1
CH4_SCENARIO_TRIALS ?= 20
# The 7 test cases after training: 30 trials each, not 100: a policy that fails runs every trial to the 100-step
# limit, and 7 x 100 such trials with two cameras rendered take ~35 min on a loaded machine, more than the scenarios.
CH4_EVAL_TRIALS ?= 30
# Fig. 4.3 from seed 0 of each method: one fine-tuning of 2 parts costs up to another training run (2 x 100 episodes
# of up to 100 steps) and the figure is a curve, not a ranking.
CH4_ADAPT_SEEDS ?= 0
CH4_METHODS := sac drq svea pad deepmdp dbc
ch4_any_protocol = $(EXPERIMENT) $(1) --seeds $(CH4_SEEDS) --jobs $(CH4_JOBS) \
	--scenarios robustness transferability cross_domain latents adaptation --adaptation-seeds $(CH4_ADAPT_SEEDS) \
	--scenario-trials $(CH4_SCENARIO_TRIALS) \
	-- $(2) uncertainty=realistic eval.trials=$(CH4_EVAL_TRIALS)
ch4_experiment = $(call ch4_any_protocol,$(1),$(2) $(CH4_SAC_PROTOCOL) train.save_buffer=true)
.PHONY: results-ch4-train results-chapter4 $(CH4_METHODS:%=results-ch4-%)
results-ch4-sac: setup
	$(call ch4_experiment,sac_cpu_realistic_ch4,pipeline=sac_cpu)
$(filter-out results-ch4-sac results-ch4-deepmdp,$(CH4_METHODS:%=results-ch4-%)): results-ch4-%: setup
	$(call ch4_experiment,$*_cpu_realistic_l2mm_3updates,pipeline=$*_cpu)
# DeepMDP in chapter 4: its transition term against a fixed target, sg(phi(s')), as the DeepMDP baseline of DBC's
# code (`next_h.detach()`): with the gradient through phi(s') as the paper writes it, DeepMDP reached 3 % on TC1 in
# `realistic`, with the fixed target 100 % (one seed each; the report's probes, `results-ch4-deepmdp-paper-form`).
results-ch4-deepmdp: setup
	$(call ch4_experiment,deepmdp_detachnext_realistic_l2mm_3updates,pipeline=deepmdp_cpu loss.detach_next_latent=true)
# DeepMDP as the paper writes it (gradient through both phi(s) and phi(s')), under the chapter-4 protocol: a probe.
.PHONY: results-ch4-deepmdp-paper-form
results-ch4-deepmdp-paper-form: setup
	$(EXPERIMENT) deepmdp_cpu_realistic_l2mm_3updates --seeds $(CH4_SEEDS) --jobs $(CH4_JOBS) -- pipeline=deepmdp_cpu \
		uncertainty=realistic eval.trials=$(CH4_EVAL_TRIALS) $(CH4_SAC_PROTOCOL) train.save_buffer=true
# MVDeepMDP in chapter 4: gPoE with the two changes that make it learn in the thesis cell (issue 9: the ELBO as
# written does not): KL balancing 0.95 and the next-step gPoE weights held constant in the joint KL.
MVDEEPMDP_CH4 ?= pipeline=mvdeepmdp_cpu loss.kl_balance=0.95 loss.detach_next_fusion_weights=true
# ... and, in `realistic` under SAC's protocol, the KL at its per-dimension scale (beta 1/128: 57 % on TC1 against
# 17 % at beta 1, one seed each; issue 10's probes).
MVDEEPMDP_CH4_REALISTIC ?= $(MVDEEPMDP_CH4) loss.beta=$(KL_PER_DIM_BETA)
results-ch4-mvdeepmdp: setup
	$(call ch4_experiment,mvdeepmdp_beta_perdim_realistic_l2mm_3updates,$(MVDEEPMDP_CH4_REALISTIC) fusion=gpoe)
# Table 4.3's block-trained rows (issue 10: where the PCB-trained policies fail on the blocks zero-shot): SAC and
# MVDeepMDP trained as in chapter 4 but on block1 / block_board, evaluated zero-shot on blocks 1-6 (cross_domain);
# the report puts them beside the PCB-trained rows (pipelines/ch4_report.py TRAINED_ELSEWHERE).
CH4_BLOCK_SCENARIO = --seeds $(CH4_SEEDS) --jobs $(CH4_JOBS) --scenarios cross_domain --scenario-trials $(CH4_SCENARIO_TRIALS)
.PHONY: results-ch4-block-trained
results-ch4-block-trained: setup
	$(EXPERIMENT) sac_cpu_realistic_ch4_block1 $(CH4_BLOCK_SCENARIO) -- pipeline=sac_cpu env.part=block1 \
		uncertainty=realistic eval.trials=$(CH4_EVAL_TRIALS) $(CH4_SAC_PROTOCOL) train.save_buffer=true
	$(EXPERIMENT) mvdeepmdp_beta_perdim_realistic_ch4_block1 $(CH4_BLOCK_SCENARIO) -- $(MVDEEPMDP_CH4_REALISTIC) \
		fusion=gpoe env.part=block1 uncertainty=realistic eval.trials=$(CH4_EVAL_TRIALS) $(CH4_SAC_PROTOCOL) \
		train.save_buffer=true
# The first chapter-4 runs, at the thesis' protocol (the presets' 5 mm / 15 deg and updates per rollout; MVDeepMDP
# at beta 1): `results/<method>_cpu_realistic/`, kept in the report's probes' table.
CH4_THESIS_PROTOCOL_RUNS := $(patsubst %,results-ch4-%-thesis-protocol,$(filter-out sac,$(CH4_METHODS)))
.PHONY: $(CH4_THESIS_PROTOCOL_RUNS) results-ch4-mvdeepmdp-thesis-protocol
$(CH4_THESIS_PROTOCOL_RUNS): results-ch4-%-thesis-protocol: setup
	$(call ch4_any_protocol,$*_cpu_realistic,pipeline=$*_cpu)
results-ch4-mvdeepmdp-thesis-protocol: setup
	$(call ch4_any_protocol,mvdeepmdp_cpu_realistic,$(MVDEEPMDP_CH4) fusion=gpoe)
# Probe of the 20k-step shortfall (issue 10): MVDeepMDP as results-ch4-mvdeepmdp but trained at the chapter-3
# disturbance (l_xy 2 mm / l_psi 3 deg), the protocol under which sac_cpu reached 100 % rolling success by 17k steps
# in `realistic`; evaluated on the 7 test cases and zero-shot on Table 4.2.
.PHONY: results-ch4-protocol-probe
results-ch4-protocol-probe: setup
	$(EXPERIMENT) mvdeepmdp_cpu_realistic_l2mm_3deg --seeds $(CH4_SEEDS) --jobs $(CH4_JOBS) --scenarios transferability \
		--scenario-trials $(CH4_SCENARIO_TRIALS) -- $(MVDEEPMDP_CH4) fusion=gpoe uncertainty=realistic \
		eval.trials=$(CH4_EVAL_TRIALS) env.l_xy_mm=2.0 env.l_psi_deg=3.0
# Second probe: MVDeepMDP at the chapter-4 disturbance with sac_cpu's 3 updates per 10-step rollout instead of 1.
.PHONY: results-ch4-update-probe
results-ch4-update-probe: setup
	$(EXPERIMENT) mvdeepmdp_cpu_realistic_3updates --seeds $(CH4_SEEDS) --jobs $(CH4_JOBS) -- $(MVDEEPMDP_CH4) \
		fusion=gpoe uncertainty=realistic eval.trials=$(CH4_EVAL_TRIALS) train.updates_per_batch=3
# Third probe: MVDeepMDP as results-ch4-mvdeepmdp with a sharper spatial softmax at init (temperature 0.1, not 1):
# at 1 the keypoints of an untrained CNN hardly move between frames and the camera embeddings vary ~35x less than
# the pose embedding (results/perception_probe_frozen/); at 0.1, ~7x less.
.PHONY: results-ch4-keypoint-probe
results-ch4-keypoint-probe: setup
	$(EXPERIMENT) mvdeepmdp_cpu_realistic_kp01 --seeds $(CH4_SEEDS) --jobs $(CH4_JOBS) -- $(MVDEEPMDP_CH4) \
		fusion=gpoe uncertainty=realistic eval.trials=$(CH4_EVAL_TRIALS) +model.encoder_kwargs.keypoint_temperature=0.1
# sac_cpu's protocol in `realistic`: the chapter-3 disturbance and 3 updates per 10-step rollout.
CH4_SAC_PROTOCOL := env.l_xy_mm=2.0 env.l_psi_deg=3.0 train.updates_per_batch=3
# Fourth probe: both of sac_cpu's differences at once (the chapter-3 2 mm / 3 deg disturbance and 3 updates per
# rollout): MVDeepMDP trained as the one image method that reaches 100 % in `realistic`.
.PHONY: results-ch4-sac-protocol-probe
results-ch4-sac-protocol-probe: setup
	$(EXPERIMENT) mvdeepmdp_cpu_realistic_l2mm_3updates --seeds $(CH4_SEEDS) --jobs $(CH4_JOBS) -- $(MVDEEPMDP_CH4) \
		fusion=gpoe uncertainty=realistic eval.trials=$(CH4_EVAL_TRIALS) $(CH4_SAC_PROTOCOL)
# Fifth probe: the same with the naive mean of the experts' means instead of gPoE, which gives each camera a fixed
# 1/M share of the fused mean whatever its std or learned weight (gPoE moved its weight off the cameras).
.PHONY: results-ch4-sac-protocol-naive-probe
results-ch4-sac-protocol-naive-probe: setup
	$(EXPERIMENT) mvdeepmdp_naive_realistic_l2mm_3updates --seeds $(CH4_SEEDS) --jobs $(CH4_JOBS) -- $(MVDEEPMDP_CH4) \
		fusion=naive uncertainty=realistic eval.trials=$(CH4_EVAL_TRIALS) $(CH4_SAC_PROTOCOL)
# Sixth probe: gPoE under the same protocol with SAC (critic, actor, collection) reading the fused posterior's mean
# instead of a sample (loss.sample_latent=false; the ELBO still samples): whether the sampling noise of z_joint, of
# the size of the camera stds, hides the small frame-to-frame variation of the camera means from the critic.
.PHONY: results-ch4-sac-protocol-mean-probe
results-ch4-sac-protocol-mean-probe: setup
	$(EXPERIMENT) mvdeepmdp_mean_realistic_l2mm_3updates --seeds $(CH4_SEEDS) --jobs $(CH4_JOBS) -- $(MVDEEPMDP_CH4) \
		fusion=gpoe loss.sample_latent=false uncertainty=realistic eval.trials=$(CH4_EVAL_TRIALS) $(CH4_SAC_PROTOCOL)
# Seventh probe: gPoE under the same protocol with the stop-gradient on the next-step posterior of every KL
# (ablation=stop_gradient; not the thesis): in `realistic` the camera posteriors of every run above collapse to
# constants (results/posterior_snr/: mean spread over 3000 frames <= 0.002 against a posterior std of 0.24-0.66),
# the ELBO's optimum for a modality whose information costs KL and buys little reward likelihood; without the
# KL's pull on the posterior only the reward and the critic shape it.
.PHONY: results-ch4-sac-protocol-stopgrad-probe
results-ch4-sac-protocol-stopgrad-probe: setup
	$(EXPERIMENT) mvdeepmdp_stopgrad_realistic_l2mm_3updates --seeds $(CH4_SEEDS) --jobs $(CH4_JOBS) -- \
		pipeline=mvdeepmdp_cpu fusion=gpoe ablation=stop_gradient uncertainty=realistic eval.trials=$(CH4_EVAL_TRIALS) \
		$(CH4_SAC_PROTOCOL)
# The protocol probes of earlier sessions, trained and evaluated on the 7 test cases only, are seed 0 of the
# chapter-4 runs above (`<method>_cpu_realistic_l2mm_3updates`; DeepMDP with its transition term against a fixed
# target, `deepmdp_detachnext_...`; MVDeepMDP probe (6) at beta 1/128, `mvdeepmdp_beta_perdim_...`): rerunning
# `make results-ch4-<method>` adds their scenarios while their checkpoints are in outputs/ (and retrains them
# where outputs/ is gone).
# Is DeepMDP's latent-model objective what keeps its cameras out? The same run without the transition term (the
# reward term alone still trains the projection); the buffer goes into the checkpoints, so a resume continues the run.
.PHONY: results-ch4-deepmdp-no-transition-probe
results-ch4-deepmdp-no-transition-probe: setup
	$(EXPERIMENT) deepmdp_notransition_realistic_l2mm_3updates --seeds $(CH4_SEEDS) --jobs $(CH4_JOBS) -- \
		pipeline=deepmdp_cpu uncertainty=realistic eval.trials=$(CH4_EVAL_TRIALS) $(CH4_SAC_PROTOCOL) loss.transition_coef=0.0 train.save_buffer=true
# DBC's bisimulation term in the form of DBC's released code (per latent dimension, Huber distances) instead of
# eq. 4's norms: under eq. 4 the L1 distance over all 128 latent dimensions is matched to a reward-scale target and
# fell from 13 to 0.9 in the first 8k env steps of the chapter-4 DBC run (its `latent_distance` log), a latent
# compressed ~15x; the code form asks that distance of each dimension.
.PHONY: results-ch4-dbc-code-form-probe
results-ch4-dbc-code-form-probe: setup
	$(EXPERIMENT) dbc_codeform_realistic_l2mm_3updates --seeds $(CH4_SEEDS) --jobs $(CH4_JOBS) -- pipeline=dbc_cpu \
		uncertainty=realistic eval.trials=$(CH4_EVAL_TRIALS) $(CH4_SAC_PROTOCOL) loss.metric_form=code train.save_buffer=true
# DBC without its bisimulation term (bisim_coef 0: its Gaussian transition on the detached next latent and its
# reward model remain, DeepMDP's fixed-target form, which reached 100 % on TC1): whether the metric term is what
# keeps DBC from learning, in either form.
.PHONY: results-ch4-dbc-no-bisim-probe
results-ch4-dbc-no-bisim-probe: setup
	$(EXPERIMENT) dbc_nobisim_realistic_l2mm_3updates --seeds $(CH4_SEEDS) --jobs $(CH4_JOBS) -- pipeline=dbc_cpu \
		uncertainty=realistic eval.trials=$(CH4_EVAL_TRIALS) $(CH4_SAC_PROTOCOL) loss.bisim_coef=0.0 train.save_buffer=true
# DrQ under SAC's protocol stays at 17 % on TC1 where sac_cpu (the same networks without augmentation) reaches 100 %.
# Its 4 px shift is larger than the whole image signal of the hidden placement error (+-2 mm moves the board 3.1 px
# at 64 px, results/camera_resolution/): only part-to-board offsets survive the shift. The same run with a 1 px shift
# (DrQ: 97 % on TC1); SVEA and PAD use the same shift (27 / 33 % at 4 px): the same probe for each. The PAD probe
# also adapts (Fig. 4.3: fine-tuning beside PAD's own reward-free adaptation): the PAD method's checkpoints were lost.
CH4_SHIFT_METHODS := drq svea pad
ch4_shift_adaptation_pad := adaptation
.PHONY: $(CH4_SHIFT_METHODS:%=results-ch4-%-shift1-probe)
$(CH4_SHIFT_METHODS:%=results-ch4-%-shift1-probe): results-ch4-%-shift1-probe: setup
	$(EXPERIMENT) $*_shift1_realistic_l2mm_3updates --seeds $(CH4_SEEDS) --jobs $(CH4_JOBS) \
		--scenarios robustness transferability cross_domain $(ch4_shift_adaptation_$*) \
		--scenario-trials $(CH4_SCENARIO_TRIALS) -- pipeline=$*_cpu \
		uncertainty=realistic eval.trials=$(CH4_EVAL_TRIALS) $(CH4_SAC_PROTOCOL) loss.pad_at_64=1 train.save_buffer=true
# SVEA at 1 px stays camera-blind (TC1 30 %, camera sensitivity 0.00) where DrQ at 1 px reads its cameras (97 %,
# 1.37). SVEA differs from DrQ by its random-convolution copy in the critic loss (svea_beta) and by one augmented
# copy instead of K = M = 2: the same 1 px run with svea_beta 0 (the shifted copy alone) separates the two.
.PHONY: results-ch4-svea-noconv-probe
results-ch4-svea-noconv-probe: setup
	$(EXPERIMENT) svea_noconv_shift1_realistic_l2mm_3updates --seeds $(CH4_SEEDS) --jobs $(CH4_JOBS) -- pipeline=svea_cpu \
		uncertainty=realistic eval.trials=$(CH4_EVAL_TRIALS) $(CH4_SAC_PROTOCOL) loss.pad_at_64=1 loss.svea_alpha=1.0 \
		loss.svea_beta=0.0 train.save_buffer=true
# Beyond the thesis (issue 10: >= 95 % within 30 fine-tuning episodes where MVDeepMDP's zero-shot is < 90 %): the
# thesis' recipe (empty buffer, training hyperparameters) against three others, FINETUNE_EPISODES each on
# FINETUNE_PARTS, from a chapter-4 MVDeepMDP run whose checkpoint and buffer are still under outputs/ (FINETUNE_RUN):
# keep_buffer_utd10 the training run's buffer kept and 10 updates per rollout; utd10 and mix_buffer each one of
# its changes (mix_buffer: RLPD's symmetric sampling, half of every batch from the training buffer kept apart, so
# the new part's transitions are not a vanishing share of 20k old ones); mix_buffer_utd10 RLPD's recipe as its paper
# runs it, the symmetric sampling at a high update ratio. The small files go to
# FINETUNE_RESULTS/adaptation_<recipe>_<episodes>ep/; a recipe whose summary.json is there is skipped.
FINETUNE_RUN ?= outputs/experiments/mvdeepmdp_beta_perdim_realistic_l2mm_3updates/seed1
FINETUNE_RESULTS ?= $(subst outputs/experiments,results,$(FINETUNE_RUN))
FINETUNE_PARTS ?= part6
FINETUNE_EPISODES ?= 30
FINETUNE_RECIPES ?= thesis keep_buffer_utd10 utd10 mix_buffer
finetune_args_thesis =
finetune_args_keep_buffer_utd10 = --keep-source-buffer -- train.updates_per_batch=10
finetune_args_utd10 = -- train.updates_per_batch=10
finetune_args_mix_buffer = --mix-source-buffer 0.5
finetune_args_mix_buffer_utd10 = --mix-source-buffer 0.5 -- train.updates_per_batch=10
finetune_recipe = (test -f $(FINETUNE_RESULTS)/adaptation_$(1)_$(FINETUNE_EPISODES)ep/summary.json || \
	$(PY) scripts/adapt.py $(FINETUNE_RUN) --parts $(FINETUNE_PARTS) --episodes $(FINETUNE_EPISODES) \
	--trials 20 --no-progress --out $(FINETUNE_RUN)/adaptation_$(1)_$(FINETUNE_EPISODES)ep --keep-in $(FINETUNE_RESULTS) \
	$(finetune_args_$(1)))
.PHONY: results-ch4-finetune-recipes
results-ch4-finetune-recipes: setup
	$(foreach r,$(FINETUNE_RECIPES),$(call finetune_recipe,$(r)) && ) true
# Figs. 4.5 / 4.7 / 4.8: MVDeepMDP variants (the gPoE / none / independent member is results-ch4-mvdeepmdp),
# each evaluated zero-shot on Table 4.2 (transferability); 3 seeds for the fusions, CH4_VARIANT_SEEDS (2) else.
CH4_VARIANT_SEEDS ?= 0 1
# Which variants a target trains (e.g. `make results-ch4-fusion CH4_FUSIONS=naive CH4_SEEDS=0`).
CH4_FUSIONS ?= poe moe naive
CH4_ABLATIONS ?= no_reward no_views no_joint_gpoe
CH4_STATE_PROCESSINGS ?= concat symlog
ch4_variant = $(EXPERIMENT) $(1) --seeds $(2) --jobs $(CH4_JOBS) --scenarios transferability $(4) \
	--scenario-trials $(CH4_SCENARIO_TRIALS) -- $(MVDEEPMDP_CH4_REALISTIC) $(3) uncertainty=realistic \
	eval.trials=$(CH4_EVAL_TRIALS) $(CH4_SAC_PROTOCOL) train.save_buffer=true
# Is MVDeepMDP's TC1 shortfall its 20k budget? Its rolling training success still rises at 20k env steps (gPoE
# seeds 0.58 / 0.30, naive 0.92 / 0.40) where SAC's and DeepMDP's reached 1.00 by 18k (their history.csv): the same
# runs trained to CH4_LONG_STEPS, CH4_LONG_FUSION picks which (gpoe: results-ch4-mvdeepmdp's runs). The budget only
# sets where training stops, so a seed whose 20k run is still under CH4_LONG_SOURCE starts from that checkpoint
# (weights, optimizers, buffer, curriculum; a fresh episode at 20k) and trains the last 10k steps alone; without
# it the seed trains from scratch.
CH4_LONG_STEPS ?= 30000
CH4_LONG_FUSION ?= naive
CH4_LONG_SOURCE ?= outputs/experiments/$(if $(filter gpoe,$(CH4_LONG_FUSION)),mvdeepmdp_beta_perdim_realistic_l2mm_3updates,mvdeepmdp_$(CH4_LONG_FUSION)_realistic_ch4)
# CH4_LONG_SCENARIOS: zero-shot scenarios the probe's runs evaluate too (none by default: the probe asks about TC1);
# a run already trained evaluates them alone, e.g. transferability for the fine-tunings' zero-shot start.
CH4_LONG_SCENARIOS ?=
ch4_long_name = mvdeepmdp_$(CH4_LONG_FUSION)_realistic_ch4_$(patsubst %000,%k,$(CH4_LONG_STEPS))
.PHONY: results-ch4-mvdeepmdp-long-probe
results-ch4-mvdeepmdp-long-probe: setup
	for s in $(CH4_SEEDS); do src=$(CH4_LONG_SOURCE)/seed$$s/checkpoints; \
		dst=outputs/experiments/$(ch4_long_name)/seed$$s/checkpoints; \
		if test -f $$src/last.pt && ! test -e $$dst && ! test -e results/$(ch4_long_name)/seed$$s/summary.json; then \
			echo "seed$$s: continuing from $$src"; mkdir -p $$dst && cp -r $$src/. $$dst/ || exit 1; fi; done
	$(EXPERIMENT) $(ch4_long_name) --seeds $(CH4_SEEDS) --jobs $(CH4_JOBS) \
		$(if $(CH4_LONG_SCENARIOS),--scenarios $(CH4_LONG_SCENARIOS) --scenario-trials $(CH4_SCENARIO_TRIALS)) \
		-- $(MVDEEPMDP_CH4_REALISTIC) \
		fusion=$(CH4_LONG_FUSION) uncertainty=realistic eval.trials=$(CH4_EVAL_TRIALS) $(CH4_SAC_PROTOCOL) \
		train.save_buffer=true train.total_env_steps=$(CH4_LONG_STEPS)
.PHONY: results-ch4-mvdeepmdp results-ch4-fusion results-ch4-ablation results-ch4-state-processing results-ch4-figures
results-ch4-fusion: setup
	for f in $(CH4_FUSIONS); do $(call ch4_variant,mvdeepmdp_$${f}_realistic_ch4,$(CH4_SEEDS),fusion=$$f,latents) || exit 1; done
results-ch4-ablation: setup
	for a in $(CH4_ABLATIONS); do \
		$(call ch4_variant,mvdeepmdp_$${a}_realistic_ch4,$(CH4_VARIANT_SEEDS),ablation=$$a) || exit 1; done
results-ch4-state-processing: setup
	for p in $(CH4_STATE_PROCESSINGS); do \
		$(call ch4_variant,mvdeepmdp_$${p}_realistic_ch4,$(CH4_VARIANT_SEEDS),state_processing=$$p) || exit 1; done
# The figures from the committed results (Figs. 4.5/4.7/4.8 curves: rolling training success; bars: Table 4.2
# zero-shot; Fig. 4.6: t-SNE + part silhouette of the fusions' and DeepMDP's latents, one panel per seed). Each
# figure takes the variants that results/ holds so far (the gPoE / none / independent member is the MVDeepMDP row).
# Each writes table.md beside its report, which the README includes (block results:chapter4/fig4_N).
CH4_GPOE := mvdeepmdp_beta_perdim_realistic_l2mm_3updates
ch4_results = $(wildcard $(addprefix results/,$(CH4_GPOE) $(1)))
ch4_figure = $(if $(word 2,$(call ch4_results,$(1))),$(PY) scripts/fusion_report.py $(call ch4_results,$(1)) \
	--group-by $(2) --max-env-steps 20000 --out results/chapter4/$(3),echo "$(3): no variant beside gPoE in results/ yet")
FIG4_6_LATENTS = $(wildcard $(foreach r,$(CH4_GPOE) mvdeepmdp_poe_realistic_ch4 mvdeepmdp_moe_realistic_ch4 \
	mvdeepmdp_naive_realistic_ch4 deepmdp_detachnext_realistic_l2mm_3updates,results/$(r)/seed*/latents/latents_*.npz))
results-ch4-figures: setup
	$(call ch4_figure,$(foreach f,poe moe naive,mvdeepmdp_$(f)_realistic_ch4),fusion,fig4_5)
	$(call ch4_figure,$(foreach a,no_reward no_views no_joint_gpoe,mvdeepmdp_$(a)_realistic_ch4),ablation,fig4_7)
	$(call ch4_figure,$(foreach p,concat symlog,mvdeepmdp_$(p)_realistic_ch4),state_processing,fig4_8)
	if [ -n "$(FIG4_6_LATENTS)" ]; then $(PY) scripts/dump_latents.py $(FIG4_6_LATENTS) --out results/chapter4/fig4_6; fi
results-ch4-train: $(CH4_METHODS:%=results-ch4-%) results-ch4-mvdeepmdp
# Tables 4.1-4.3, rliable intervals and the ranking verdicts from whatever results/ holds.
results-chapter4: setup
	$(PY) scripts/ch4_report.py --out results/chapter4
# Benchmarks whose figures the README quotes (ratios are measured within one run).
results-bench: setup
	mkdir -p results/benchmarks
	$(PY) scripts/bench_env.py --json --uncertainty thesis | tail -1 > results/benchmarks/bench_env_thesis.json
	$(PY) scripts/bench_env.py --json --uncertainty realistic | tail -1 > results/benchmarks/bench_env_realistic.json
	$(PY) scripts/bench_eval.py --json | tail -1 > results/benchmarks/bench_eval.json
# sync, Ape-X (1 and 2 actor processes) and Ray (2 remote actors, a Ray instance on this machine) side by side, sac_state
BENCH_COLLECTION_ARGS ?= pipeline=sac_state train.total_env_steps=2000
.PHONY: bench-collectors
bench-collectors: setup
	mkdir -p results/benchmarks
	$(PY) scripts/bench_collection.py --json --collectors sync apex apex:2 ray:2 --out results/benchmarks/bench_collectors.json \
		$(BENCH_COLLECTION_ARGS)
# --- Robot bridge (issue 11): the figures the README quotes ------------------------------------------------
.PHONY: bench-bridge hostile-input results-bridge-eval
bench-bridge: setup
	$(PY) scripts/bench_bridge.py --json
hostile-input: setup
	$(PY) scripts/hostile_input.py --json
# scripts/evaluate.py in-process and through scripts/serve_cell.py (same seed, realistic cell): the two
# eval.csv must be byte for byte equal.
BRIDGE_PORT ?= 8765
BRIDGE_EVAL := $(PY) scripts/evaluate.py policy=pose_servo eval.trials=10 eval.record_video=false eval.progress=false \
	uncertainty=realistic
results-bridge-eval: setup
	$(BRIDGE_EVAL) hydra.run.dir=results/bridge/eval_in_process
	$(PY) scripts/serve_cell.py --port $(BRIDGE_PORT) part=part1 pixels=false grasp_noise_mm=0.5 grasp_noise_deg=3.0 \
		target_error_mm=2.0 target_error_deg=3.0 pose_noise_mm=0.03 pose_noise_deg=0.02 wrench_noise_n=0.1 \
		wrench_noise_nmm=5.0 camera_fovy_deg=30.0 camera_tilt_deg=45.0 & server=$$!; sleep 15; \
	$(BRIDGE_EVAL) +env.backend=bridge +env.address=http://127.0.0.1:$(BRIDGE_PORT) \
		hydra.run.dir=results/bridge/eval_bridge; status=$$?; kill $$server; exit $$status
	cmp results/bridge/eval_in_process/eval.csv results/bridge/eval_bridge/eval.csv && echo "eval.csv: bitwise equal"
