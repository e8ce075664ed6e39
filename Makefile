# vbeam: install, test, demo, benchmarks.
# `make install` makes a project virtual environment in .venv (PEP 668: a stock Debian/Ubuntu
# refuses pip outside one) and every other target uses it; PYTHON/VENV override both.
VENV ?= .venv
SYSTEM_PYTHON ?= python3
PYTHON ?= $(VENV)/bin/python
PIP ?= $(PYTHON) -m pip
APT_PACKAGES = flite sctk python3-venv sphinxtrain sphinxbase-utils pocketsphinx \
  ros-core python3-rospy python3-rosbag python3-rostopic python3-genpy python3-sensor-msgs python3-std-msgs \
  python3-trajectory-msgs
# vbeam live: Debian's ROS 1 Python packages live in the system dist-packages; a .pth file appended after
# the venv's site-packages lets the venv import them (pip's numpy & co. still come first).
ROS_PYTHONPATH ?= /usr/lib/python3/dist-packages

.PHONY: install venv test lint typecheck unit bench

install: venv
	$(PIP) install -q -e '.[dev]'
	@if [ -d $(ROS_PYTHONPATH)/rospy ]; then \
	  site=$$($(PYTHON) -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])'); \
	  echo $(ROS_PYTHONPATH) > "$$site/zz-debian-ros.pth"; \
	  $(PYTHON) -c 'import rospy, numpy' || { echo "error: rospy is not importable from $(PYTHON)" >&2; exit 1; }; \
	else \
	  echo "note: ROS 1 (python3-rospy) is not installed: vbeam live and its tests are unavailable"; \
	fi

venv:
	@if command -v apt-get >/dev/null 2>&1 && [ "$$(id -u)" = 0 ]; then \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(APT_PACKAGES); \
	elif ! command -v flite >/dev/null 2>&1; then \
	  echo "note: install $(APT_PACKAGES) with your package manager (flite is needed by vbeam simulate)"; \
	fi
	@if [ ! -x $(PYTHON) ]; then \
	  $(SYSTEM_PYTHON) -m venv $(VENV) || { \
	    echo "error: '$(SYSTEM_PYTHON) -m venv $(VENV)' failed: install python3-venv (sudo apt-get install python3-venv) and rerun make install" >&2; exit 1; }; \
	fi
	@$(PIP) install -q --upgrade pip

test: unit lint typecheck

unit:
	$(PYTHON) -m pytest -q

# ruff (with the complexity limit, C901) and the import contracts of pyproject.toml (import-linter)
lint:
	$(PYTHON) -m ruff check vbcli tests benchmarks studies
	$(dir $(PYTHON))lint-imports --no-cache --no-logo

typecheck:
	$(PYTHON) -m mypy vbcli

bench:
	$(PYTHON) benchmarks/run.py

# ---------------------------------------------------------------------------
# The jobs users come for: make demo, make reproduce, make figures.
# docs/reproduce.md explains every target; all steps are real file targets,
# so a rerun redoes only what changed and `make -jN` runs steps in parallel
# (the take's manifest updates are locked).

VBEAM ?= $(VENV)/bin/vbeam
Q ?= -q

# Every method in vbeam's registry (vbcli.dsp.beamformers.BEAMFORMERS).
ifeq ($(origin METHODS), undefined)
METHODS := $(shell $(VBEAM) experiment methods 2>/dev/null)
endif
BASELINE ?= beamformit
SCORE_JOBS ?= 1
ifneq ($(filter demo figures reproduce,$(MAKECMDGOALS)),)
ifeq ($(strip $(METHODS)),)
$(error '$(VBEAM) experiment methods' listed no methods: run make install first, or pass VBEAM='python -m vbcli')
endif
endif

# --- make demo: the sample bag through every step -------------------------
DEMO ?= demo
DEMO_SEED ?= 1
# The sample preset is at the paper's 5 dB, where the bundled pocketsphinx model saturates
# (about 100 % WER for every method); the demo runs it at 15 dB so that methods differ.
# make demo DEMO_SNR=5 gives the paper's operating point.
DEMO_SNR ?= 15
DEMO_TAKE = $(DEMO)/NST-1
DEMO_LOGS = $(DEMO)/logs
DEMO_BEAMS = $(foreach m,$(METHODS),$(DEMO_TAKE)/beams/$(m).wav)
DEMO_SCORES = $(foreach m,$(METHODS),$(DEMO_TAKE)/scores/$(m).json)

.PHONY: demo demo-clean figures reproduce reproduce-clean reproduce-figures recognisers
# Every product is named in an explicit rule (beams: by the eval rules), so make never
# treats one as intermediate and deletes it.

demo: $(DEMO)/report/report.md $(DEMO)/eval.csv
	@echo
	@echo "== vbeam demo: the sample bag (NST-1, 4 utterances, $(DEMO_SNR) dB SNR, RT60 0.5 s), every method"
	@echo
	@cat $(DEMO)/report/report.md
	@echo
	@echo "Signal quality against the direct-path and early speech images, truth/clean_direct.wav and"
	@echo "truth/clean_early.wav (vbeam beamform --eval):"
	@echo
	@$(VBEAM) experiment table $(DEMO)/eval.csv
	@echo
	@echo "Tracking (vbeam track) against the simulator's truth, degrees:"
	@echo
	@$(VBEAM) experiment table $(DEMO)/tracking.csv
	@echo
	@echo "outputs: $(DEMO)/sample.bag, $(DEMO_TAKE)/ (aoi.csv, beams/, scores/), $(DEMO)/aoi.png,"
	@echo "         $(DEMO)/report/ (report.md, report.csv, wer.png), $(DEMO)/eval.csv, $(DEMO)/tracking.csv, $(DEMO_LOGS)/"

$(DEMO)/sample.bag:
	@mkdir -p $(DEMO)
	$(VBEAM) simulate $(Q) --preset sample --seed $(DEMO_SEED) --snr $(DEMO_SNR) -o $@ --overwrite > $(DEMO)/simulate.txt

$(DEMO_TAKE)/audio.wav: $(DEMO)/sample.bag
	$(VBEAM) extract $(Q) $< -o $(DEMO_TAKE) --overwrite > $(DEMO)/extract.txt

$(DEMO_TAKE)/aoi.csv: $(DEMO_TAKE)/audio.wav
	$(VBEAM) track $(Q) $(DEMO_TAKE) --overwrite

$(DEMO)/aoi.png: $(DEMO_TAKE)/aoi.csv
	$(VBEAM) experiment plot-aoi $(Q) $(DEMO_TAKE) -o $@ --overwrite

$(DEMO_TAKE)/beams/%.wav: $(DEMO_TAKE)/audio.wav
	@mkdir -p $(DEMO_LOGS)
	$(VBEAM) beamform $(Q) $(DEMO_TAKE) --method $* --overwrite > $(DEMO_LOGS)/beamform-$*.txt

$(foreach m,$(filter %-aoi,$(METHODS)),$(DEMO_TAKE)/beams/$(m).wav): $(DEMO_TAKE)/aoi.csv

$(DEMO_TAKE)/scores/%.json: $(DEMO_TAKE)/beams/%.wav
	@mkdir -p $(DEMO_LOGS)
	$(VBEAM) score $(Q) $(DEMO_TAKE) --beam $* --overwrite -j $(SCORE_JOBS) > $(DEMO_LOGS)/score-$*.txt

$(DEMO)/report/report.md: $(DEMO_SCORES)
	$(VBEAM) report $(Q) $(DEMO_TAKE) --baseline $(BASELINE) -o $(DEMO)/report --overwrite > /dev/null

$(DEMO)/eval.csv: $(DEMO_BEAMS)
	$(VBEAM) experiment eval $(DEMO_TAKE) -o $@ --overwrite

$(DEMO)/tracking.csv: $(DEMO_TAKE)/aoi.csv
	$(VBEAM) experiment aoi $(DEMO_TAKE) -o $@ --overwrite

demo: $(DEMO)/tracking.csv $(DEMO)/aoi.png

demo-clean:
	rm -rf $(DEMO)

# --- make figures: the README's images, from the demo outputs --------------
figures: docs/img/aoi.png docs/img/wer.png

docs/img/aoi.png: $(DEMO)/aoi.png
	@mkdir -p docs/img
	cp $< $@

docs/img/wer.png: $(DEMO)/report/report.md
	@mkdir -p docs/img
	cp $(DEMO)/report/wer.png $@

# --- make reproduce: the paper's experiment in simulation ------------------
# Your own recordings instead of the simulation: BAGS="a.bag b.bag" REFS="a_refs b_refs"
# (a Kaldi dir or an STM file per bag, same order; the condition is the bag's name);
# optionally TRUTHS="a.truth b.truth" (ground-truth folders, for the tracking error).
BAGS ?=
REFS ?=
TRUTHS ?=
# Everything of a run goes into RESULTS; your bags' run defaults to its own folder, results/user,
# so that it never replaces a simulated run's summary.md and tracking.csv.
ifeq ($(strip $(BAGS)),)
RESULTS ?= results
else
RESULTS ?= results/user
endif
UTTS ?= 60
SNRS ?= 5 10 15 20
CONDITIONS ?= NST-1 NST-2 VbST-1 VbST-2
# Beam names: a method of the registry, or METHOD+pf for that method with the post-filter
# (vbeam beamform --method METHOD --postfilter, which names its beam METHOD+pf).
REPRO_METHODS ?= beamformit beamformit-aoi ds-aoi ref ds mvdr-aoi beamformit+pf beamformit-aoi+pf ds-aoi+pf mvdr-aoi+pf
ifneq ($(filter reproduce reproduce-figures,$(MAKECMDGOALS)),)
ifeq ($(filter $(BASELINE),$(REPRO_METHODS)),)
$(error BASELINE=$(BASELINE) is not one of REPRO_METHODS ($(REPRO_METHODS)): add it to REPRO_METHODS or choose another BASELINE)
endif
endif
SEED ?= 1
# The recogniser every beam is scored with: adapted (the bundled en-us model MAP-adapted to
# simulated EbT-like training data, vbeam simulate --train + vbeam adapt, with the task trigram of
# vbeam lm), tasklm (the bundled acoustic model with the task trigram) or bundled (pocketsphinx's
# own model and LM: the ablation).
RECOGNISER ?= adapted
TRAIN_UTTS ?= 800
TRAIN_SEED ?= $(SEED)
ADAPT_JOBS ?= 1
MODEL_DIR = $(RESULTS)/model
TRAIN_TAKE = $(MODEL_DIR)/train
MAP_MODEL = $(MODEL_DIR)/map
TASK_LM = $(MODEL_DIR)/task.lm.bin
ifeq ($(RECOGNISER),adapted)
SCORE_OPTS = --hmm $(MAP_MODEL) --lm $(TASK_LM)
SCORE_DEPS = $(MAP_MODEL)/manifest.json $(TASK_LM)
else ifeq ($(RECOGNISER),tasklm)
SCORE_OPTS = --lm $(TASK_LM)
SCORE_DEPS = $(TASK_LM)
else ifeq ($(RECOGNISER),bundled)
SCORE_OPTS =
SCORE_DEPS =
else
$(error RECOGNISER=$(RECOGNISER): use adapted, tasklm or bundled)
endif
# The recogniser, trained once: EbT-like training take (train split only) -> MAP model; task LM.
$(TRAIN_TAKE)/audio.wav:
	@mkdir -p $(MODEL_DIR)
	$(VBEAM) simulate $(Q) --train --utterances $(TRAIN_UTTS) --seed $(TRAIN_SEED) -o $(TRAIN_TAKE) --overwrite \
	  > $(MODEL_DIR)/train.txt
$(MAP_MODEL)/manifest.json: $(TRAIN_TAKE)/audio.wav
	$(VBEAM) adapt $(Q) $(TRAIN_TAKE) -o $(MAP_MODEL) --jobs $(ADAPT_JOBS) --overwrite > $(MODEL_DIR)/adapt.txt
$(TASK_LM):
	@mkdir -p $(MODEL_DIR)
	$(VBEAM) lm $(Q) -o $@ --overwrite > $(MODEL_DIR)/lm.txt

# take_rules(DIR, COND): track, beamform, score and evaluate the take DIR/COND.
define take_rules
$(1)/$(2)/aoi.csv: $(1)/$(2)/audio.wav
	$$(VBEAM) track $$(Q) $(1)/$(2) --overwrite
$(1)/$(2)/beams/%.wav: $(1)/$(2)/audio.wav
	@mkdir -p $(1)/logs
	$$(VBEAM) beamform $$(Q) $(1)/$(2) --method $$* --overwrite > $(1)/logs/$(2)-beamform-$$*.txt
$(1)/$(2)/beams/%+pf.wav: $(1)/$(2)/audio.wav
	@mkdir -p $(1)/logs
	$$(VBEAM) beamform $$(Q) $(1)/$(2) --method $$* --postfilter --overwrite > $(1)/logs/$(2)-beamform-$$*+pf.txt
$(foreach m,$(filter %-aoi %-aoi+pf,$(REPRO_METHODS)),$(1)/$(2)/beams/$(m).wav): $(1)/$(2)/aoi.csv
$(1)/$(2)/scores/%.json: $(1)/$(2)/beams/%.wav $$(SCORE_DEPS)
	@mkdir -p $(1)/logs
	$$(VBEAM) score $$(Q) $(1)/$(2) --beam $$* $$(SCORE_OPTS) --overwrite -j $$(SCORE_JOBS) > $(1)/logs/$(2)-score-$$*.txt
$(1)/eval/$(2).csv: $(foreach m,$(REPRO_METHODS),$(1)/$(2)/beams/$(m).wav)
	@mkdir -p $(1)/eval
	$$(VBEAM) experiment eval $(1)/$(2) -o $$@ --overwrite
$(1)/tracking/$(2).csv: $(1)/$(2)/aoi.csv
	@mkdir -p $(1)/tracking
	$$(VBEAM) experiment aoi $(1)/$(2) -o $$@ --overwrite
endef

scores_of = $(foreach c,$(2),$(foreach m,$(REPRO_METHODS),$(1)/$(c)/scores/$(m).json))

# image_rules(COND): render one condition once (speech, noise and robot images per channel).
define image_rules
$(RESULTS)/images/$(1)/images.json:
	@mkdir -p $(RESULTS)/images
	$$(VBEAM) simulate $$(Q) --condition $(1) --utterances $$(UTTS) --seed $$(SEED) --images $(RESULTS)/images/$(1) \
	  --overwrite > $(RESULTS)/images/$(1).txt
endef

# sim_rules(SNR, COND): mix one condition at one SNR from its images, extract it.
define sim_rules
$(RESULTS)/snr$(1)/bags/$(2).bag: $(RESULTS)/images/$(2)/images.json
	@mkdir -p $(RESULTS)/snr$(1)/bags
	$$(VBEAM) simulate $$(Q) --mix-from $(RESULTS)/images/$(2) --snr $(1) -o $$@ --overwrite \
	  > $(RESULTS)/snr$(1)/bags/$(2).txt
$(RESULTS)/snr$(1)/$(2)/audio.wav: $(RESULTS)/snr$(1)/bags/$(2).bag
	$$(VBEAM) extract $$(Q) $$< -o $(RESULTS)/snr$(1)/$(2) --overwrite > $(RESULTS)/snr$(1)/bags/$(2).extract.txt
$(call take_rules,$(RESULTS)/snr$(1),$(2))
endef

# report_rules(DIR, CONDS): the WER table of one SNR (or of your bags), with its pooled tests.
define report_rules
$(1)/report/report.csv: $(call scores_of,$(1),$(2))
	$$(VBEAM) report $$(Q) $(foreach c,$(2),$(1)/$(c)) --baseline $$(BASELINE) -o $(1)/report --overwrite > /dev/null
endef

ifeq ($(strip $(BAGS)),)
SNR_DIRS = $(foreach s,$(SNRS),$(RESULTS)/snr$(s))
$(foreach c,$(CONDITIONS),$(eval $(call image_rules,$(c))))
$(foreach s,$(SNRS),$(foreach c,$(CONDITIONS),$(eval $(call sim_rules,$(s),$(c)))))
$(foreach d,$(SNR_DIRS),$(eval $(call report_rules,$(d),$(CONDITIONS))))
REPORTS = $(foreach d,$(SNR_DIRS),$(d)/report/report.csv)
# every take of every SNR in one report: the pooled verdicts over conditions and SNRs
POOLED = $(RESULTS)/pooled/pooled.csv
$(POOLED): $(foreach d,$(SNR_DIRS),$(call scores_of,$(d),$(CONDITIONS)))
	$(VBEAM) report $(Q) $(foreach d,$(SNR_DIRS),$(foreach c,$(CONDITIONS),$(d)/$(c))) --baseline $(BASELINE) \
	  -o $(RESULTS)/pooled --overwrite > /dev/null
EVALS = $(foreach d,$(SNR_DIRS),$(foreach c,$(CONDITIONS),$(d)/eval/$(c).csv))
TRACKING = $(foreach d,$(SNR_DIRS),$(foreach c,$(CONDITIONS),$(d)/tracking/$(c).csv))
CURVES = $(RESULTS)/wer_vs_snr.csv
else
ifneq ($(words $(BAGS)),$(words $(REFS)))
$(error give one reference (REFS=...) per bag (BAGS=...): $(words $(BAGS)) bags, $(words $(REFS)) references)
endif
ifneq ($(strip $(TRUTHS)),)
ifneq ($(words $(BAGS)),$(words $(TRUTHS)))
$(error give ground truth (TRUTHS=...) for every bag or none: $(words $(BAGS)) bags, $(words $(TRUTHS)) truths)
endif
endif
# Your bags' run has vbeam batch's layout (BAGS --refs ... -o RESULTS): the takes RESULTS/<bag name>/
# beside RESULTS/model/, report/, logs/, tracking/, tracking.csv and summary.md.
USER_CONDS = $(foreach b,$(BAGS),$(basename $(notdir $(b))))
USER_TWICE = $(foreach c,$(sort $(USER_CONDS)),$(if $(word 2,$(filter $(c),$(USER_CONDS))),$(c)))
ifneq ($(strip $(USER_TWICE)),)
$(error BAGS: two bags are named '$(firstword $(USER_TWICE))' (a take is named after its bag): rename or link one under another name)
endif
USER_TAKEN = $(filter model report logs tracking tracking.csv summary.md,$(USER_CONDS))
ifneq ($(strip $(USER_TAKEN)),)
$(error BAGS: a bag named '$(firstword $(USER_TAKEN))' would be written over $(RESULTS)/$(firstword $(USER_TAKEN)) (the run's own output): rename or link the bag under another name)
endif
define user_rules
$(RESULTS)/$(basename $(notdir $(1)))/audio.wav: $(1)
	$$(VBEAM) extract $$(Q) $(1) --refs $(2) $(if $(3),--truth $(3)) -o $(RESULTS)/$(basename $(notdir $(1))) --overwrite
$(call take_rules,$(RESULTS),$(basename $(notdir $(1))))
endef
$(foreach i,$(shell seq 1 $(words $(BAGS))),$(eval $(call user_rules,$(word $(i),$(BAGS)),$(word $(i),$(REFS)),$(word $(i),$(TRUTHS)))))
$(eval $(call report_rules,$(RESULTS),$(USER_CONDS)))
SNR_DIRS = $(RESULTS)
REPORTS = $(RESULTS)/report/report.csv
EVALS =
TRACKING = $(foreach c,$(USER_CONDS),$(RESULTS)/tracking/$(c).csv)
CURVES =
POOLED =
endif

# make reproduce SCHEDULER=tcp://host:8786: the same graph (the same commands and files) on a
# Dask cluster, through vbeam batch (--reproduce, or your BAGS with --refs; docs/cluster.md);
# BATCH_WORKERS=N instead runs it on a local Dask cluster of N workers.
SCHEDULER ?=
BATCH_WORKERS ?=
BATCH_COMMON = $(foreach m,$(REPRO_METHODS),--method $(m)) --baseline $(BASELINE) --score-jobs $(SCORE_JOBS) \
  --recogniser $(RECOGNISER) --train-utterances $(TRAIN_UTTS) --train-seed $(TRAIN_SEED) --adapt-jobs $(ADAPT_JOBS) \
  --overwrite $(if $(SCHEDULER),--scheduler $(SCHEDULER)) $(if $(BATCH_WORKERS),--workers $(BATCH_WORKERS))
ifeq ($(strip $(BAGS)),)
BATCH_ARGS = --reproduce -o $(RESULTS) --utterances $(UTTS) $(foreach s,$(SNRS),--snr $(s)) \
  $(foreach c,$(CONDITIONS),--condition $(c)) --seed $(SEED) $(BATCH_COMMON)
else
BATCH_ARGS = $(BAGS) $(foreach r,$(REFS),--refs $(r)) $(foreach t,$(TRUTHS),--truth $(t)) -o $(RESULTS) $(BATCH_COMMON)
endif

ifeq ($(strip $(SCHEDULER)$(BATCH_WORKERS)),)
reproduce: $(RESULTS)/summary.md
	@cat $<
else
reproduce:
	$(VBEAM) batch $(BATCH_ARGS)
	@cat $(RESULTS)/summary.md
endif

$(RESULTS)/wer_vs_snr.csv: $(REPORTS)
	$(VBEAM) experiment curves $(foreach s,$(SNRS),$(s)=$(RESULTS)/snr$(s)/report/report.csv) \
	  --baseline $(BASELINE) -o $(RESULTS) --overwrite

$(RESULTS)/eval.csv: $(EVALS)
	$(VBEAM) experiment concat $^ -o $@ --overwrite

$(RESULTS)/tracking.csv: $(TRACKING)
	$(VBEAM) experiment concat $^ -o $@ --overwrite

$(RESULTS)/summary.md: $(REPORTS) $(CURVES) $(if $(EVALS),$(RESULTS)/eval.csv) $(RESULTS)/tracking.csv $(POOLED)
	$(VBEAM) experiment summary $(foreach d,$(SNR_DIRS),$(d)/report/report.csv) \
	  $(if $(CURVES),--curves $(RESULTS)/wer_vs_snr.csv) $(if $(EVALS),--eval $(RESULTS)/eval.csv) \
	  --tracking $(RESULTS)/tracking.csv $(if $(POOLED),--pooled $(POOLED)) --baseline $(BASELINE) -o $@ --overwrite

# The recogniser grid (docs/reproduce.md, "The recognisers on the default run"), on a finished
# reproduce run: each recogniser of RECOGNISERS decodes the REC_BEAM beam of every take of REC_SNRS
# and the clean reverberant image (truth/clean.wav) of each head mode (REC_CLEAN_CELLS); vbeam report compares them cell by cell with
# the first one and pools the pairs of RECOGNISER_PAIRS over the cells.  The names: bundled, mllr or
# map (the acoustic model: pocketsphinx's own, or adapted to the training take by MLLR or MAP), or
# map-lovo / mllr-lovo (each voice decoded by a MAP / MLLR model adapted without that voice: leave one
# voice out); with +lm the task trigram, without it pocketsphinx's own LM (about 6x the decoding time).
RECOGNISERS ?= bundled+lm mllr+lm map+lm map-lovo+lm mllr-lovo+lm
RECOGNISER_PAIRS ?= bundled+lm:mllr+lm bundled+lm:map+lm mllr+lm:map+lm map+lm:map-lovo+lm mllr+lm:mllr-lovo+lm \
  map-lovo+lm:mllr-lovo+lm bundled+lm:mllr-lovo+lm bundled:mllr bundled:map bundled:bundled+lm map:map+lm
REC_SNRS ?= $(SNRS)
REC_BEAM ?= $(BASELINE)
REC_DIR ?= $(RESULTS)/recognisers
VOICES ?= awb kal16 rms slt
MLLR_MODEL = $(MODEL_DIR)/mllr
# lovo_model(VOICE, KIND): the KIND (map or mllr) model adapted without VOICE; lovo_kind(RECOGNISER)
lovo_model = $(MODEL_DIR)/$(2)-without-$(1)
lovo_kind = $(firstword $(subst -lovo, ,$(1)))
rec_lm = $(if $(filter %+lm,$(1)),--lm $(TASK_LM))
rec_lm_deps = $(if $(filter %+lm,$(1)),$(TASK_LM))
rec_model = $(if $(filter mllr mllr+lm,$(1)),$(MLLR_MODEL),$(if $(filter map map+lm,$(1)),$(MAP_MODEL)))
rec_pairs = $(strip $(foreach p,$(RECOGNISER_PAIRS),$(if $(and $(filter $(word 1,$(subst :, ,$(p))),$(RECOGNISERS)),$(filter \
  $(word 2,$(subst :, ,$(p))),$(RECOGNISERS))),--pair $(p))))
$(MLLR_MODEL)/manifest.json: $(TRAIN_TAKE)/audio.wav
	$(VBEAM) adapt $(Q) $(TRAIN_TAKE) --method mllr -o $(MLLR_MODEL) --jobs $(ADAPT_JOBS) --overwrite \
	  > $(MODEL_DIR)/adapt-mllr.txt
$(call lovo_model,%,map)/manifest.json: $(TRAIN_TAKE)/audio.wav
	$(VBEAM) adapt $(Q) $(TRAIN_TAKE) --exclude-speaker $* -o $(call lovo_model,$*,map) --jobs $(ADAPT_JOBS) \
	  --overwrite > $(MODEL_DIR)/adapt-map-without-$*.txt
$(call lovo_model,%,mllr)/manifest.json: $(TRAIN_TAKE)/audio.wav
	$(VBEAM) adapt $(Q) $(TRAIN_TAKE) --method mllr --exclude-speaker $* -o $(call lovo_model,$*,mllr) \
	  --jobs $(ADAPT_JOBS) --overwrite > $(MODEL_DIR)/adapt-mllr-without-$*.txt

# rec_rules(RECOGNISER, CELL, AUDIO, REFS, NEEDS): REC_DIR/CELL/scores/RECOGNISER.json, once NEEDS is
# made (the beam, or the take's audio.wav, which vbeam extract writes with truth/clean.wav); the
# condition is CELL's last part (snr5/NST-1 -> NST-1; the folder above it names the cell's group).
define rec_rules
ifeq ($(filter %-lovo %-lovo+lm,$(1)),)
$(REC_DIR)/$(2)/scores/$(1).json: $(5) $(call rec_lm_deps,$(1)) $(if $(call rec_model,$(1)),$(call rec_model,$(1))/manifest.json)
	@mkdir -p $$(@D) $(REC_DIR)/logs
	$$(VBEAM) score $$(Q) $(3) --refs $(4) $(if $(call rec_model,$(1)),--hmm $(call rec_model,$(1))) $(call rec_lm,$(1)) \
	  --system $(1) --condition $(notdir $(2)) -o $$@ --overwrite -j $$(SCORE_JOBS) > $(REC_DIR)/logs/$(subst /,-,$(2))-$(1).txt
else
$(foreach v,$(VOICES),$(REC_DIR)/$(2)/parts/$(1)/$(v)/hyp.trn): $(REC_DIR)/$(2)/parts/$(1)/%/hyp.trn: $(5) \
  $(call rec_lm_deps,$(1)) $(call lovo_model,%,$(call lovo_kind,$(1)))/manifest.json
	@mkdir -p $$(@D) $(REC_DIR)/logs
	$$(VBEAM) score $$(Q) $(3) --refs $(4) --speaker $$* --hmm $(call lovo_model,$$*,$(call lovo_kind,$(1))) $(call rec_lm,$(1)) \
	  --system $(1) --condition $(notdir $(2)) --trn $$(@D) -o $$(@D)/score.json --overwrite -j $$(SCORE_JOBS) \
	  > $(REC_DIR)/logs/$(subst /,-,$(2))-$(1)-$$*.txt
$(REC_DIR)/$(2)/scores/$(1).json: $(foreach v,$(VOICES),$(REC_DIR)/$(2)/parts/$(1)/$(v)/hyp.trn)
	@mkdir -p $$(@D)
	cat $$^ > $(REC_DIR)/$(2)/parts/$(1)/hyp.trn
	$$(VBEAM) score $$(Q) $(3) --refs $(4) --decoder hyp --hyp $(REC_DIR)/$(2)/parts/$(1)/hyp.trn --system $(1) \
	  --condition $(notdir $(2)) -o $$@ --overwrite > $(REC_DIR)/logs/$(subst /,-,$(2))-$(1).txt
endif
endef
REC_BEAM_CELLS = $(foreach s,$(REC_SNRS),$(foreach c,$(CONDITIONS),snr$(s)/$(c)))
# one clean cell per speech image: the conditions of one head mode (NST-1 and NST-2, VbST-1 and VbST-2)
# differ only in their noise, so they share it; the first of each mode stands for it.
REC_CLEAN_CELLS = $(foreach m,NST VbST,$(addprefix clean/,$(firstword $(filter $(m)-%,$(CONDITIONS)))))
REC_IMAGE_SNR = $(firstword $(SNRS))
ifeq ($(strip $(BAGS)),)
$(foreach r,$(RECOGNISERS),$(foreach cell,$(REC_BEAM_CELLS),$(eval $(call rec_rules,$(r),$(cell),\
  $(RESULTS)/$(cell)/beams/$(REC_BEAM).wav,$(RESULTS)/$(cell)/refs,$(RESULTS)/$(cell)/beams/$(REC_BEAM).wav))))
$(foreach r,$(RECOGNISERS),$(foreach c,$(notdir $(REC_CLEAN_CELLS)),$(eval $(call rec_rules,$(r),clean/$(c),\
  $(RESULTS)/snr$(REC_IMAGE_SNR)/$(c)/truth/clean.wav,$(RESULTS)/snr$(REC_IMAGE_SNR)/$(c)/refs,\
  $(RESULTS)/snr$(REC_IMAGE_SNR)/$(c)/audio.wav))))
endif
rec_scores = $(foreach cell,$(1),$(foreach r,$(RECOGNISERS),$(REC_DIR)/$(cell)/scores/$(r).json))
$(REC_DIR)/report-beam/report.csv: $(call rec_scores,$(REC_BEAM_CELLS))
	$(VBEAM) report $(Q) $^ --baseline $(firstword $(RECOGNISERS)) $(rec_pairs) -o $(REC_DIR)/report-beam --overwrite > /dev/null
	$(VBEAM) experiment voices $(Q) $^ -o $(REC_DIR)/report-beam/voices.csv --overwrite > $(REC_DIR)/report-beam/voices.md
$(REC_DIR)/report-clean/report.csv: $(call rec_scores,$(REC_CLEAN_CELLS))
	$(VBEAM) report $(Q) $^ --baseline $(firstword $(RECOGNISERS)) $(rec_pairs) -o $(REC_DIR)/report-clean --overwrite > /dev/null
	$(VBEAM) experiment voices $(Q) $^ -o $(REC_DIR)/report-clean/voices.csv --overwrite > $(REC_DIR)/report-clean/voices.md

ifeq ($(strip $(BAGS)),)
recognisers: $(if $(REC_SNRS),$(REC_DIR)/report-beam/report.csv) $(REC_DIR)/report-clean/report.csv
	@$(if $(REC_SNRS),cat $(REC_DIR)/report-beam/report.md $(REC_DIR)/report-beam/voices.md;) \
	  cat $(REC_DIR)/report-clean/report.md $(REC_DIR)/report-clean/voices.md
else
recognisers:
	@echo "make recognisers: the recogniser grid needs a simulated run's clean images; BAGS=... has none" >&2; exit 2
endif

reproduce-clean:
	rm -rf $(RESULTS)

# The figures of docs/reproduce.md, from a finished reproduce run.
reproduce-figures: $(RESULTS)/summary.md
	@mkdir -p docs/img
	cp $(RESULTS)/wer_vs_snr.png docs/img/reproduce-wer-vs-snr.png
	cp $(firstword $(SNR_DIRS))/report/wer.png docs/img/reproduce-wer-snr$(firstword $(SNRS)).png
