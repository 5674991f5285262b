# make demo: the main job on built-in data.  make test: the suite.  Both set everything up first.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: install tools demo test bench bench-sweep bench-gesture bench-face bench-mocap bench-simspeed mocap-tune mocap-features paper study calibrate clean estimates bench-cache

# Oclgrind (instruction counts and out-of-bounds/race checks) comes from Debian; installed when root.
OCLGRIND_PKGS := oclgrind liboclgrind-dev opencl-c-headers g++

install: $(STAMP)

$(STAMP): pyproject.toml setup.py cellsim/sim/_core.pyx build-constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	# mvtb-images is an sdist whose setup.py needs an older setuptools than cellsim's own build does
	PIP_BUILD_CONSTRAINT=build-constraints.txt $(BIN)/python -m pip install --quiet 'mvtb-images==1.1'
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: install
	$(BIN)/cellsim demo --out out
	$(BIN)/cellsim run mocap --report out/mocap.report.json --video-out out/mocap.mp4 --trace out/mocap.trace.json --plot out/mocap-errors.png
	$(BIN)/cellsim run gesture --report out/gesture.report.json --video-out out/gesture.mp4
	$(BIN)/cellsim run face --report out/face.report.json --video-out out/face.mp4 --trace out/face.trace.json
	rm -rf out/study-spes   # a study resumes only with the code that began it: the demo's starts afresh
	$(BIN)/cellsim sweep mocap --set spes=1,2,4,8,16 --frames 8 --out out/study-spes
	$(BIN)/cellsim study report out/study-spes

tools:
	@if [ ! -e /usr/lib/oclgrind/liboclgrind-rt-icd.so ] || [ ! -e /usr/include/oclgrind/Plugin.h ] || \
	    [ ! -e /usr/include/CL/cl.h ] || ! command -v g++ >/dev/null; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    echo "installing $(OCLGRIND_PKGS) (Debian)"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(OCLGRIND_PKGS) >/dev/null; \
	  else \
	    echo "note: Oclgrind tests will be skipped; to run them: apt-get install $(OCLGRIND_PKGS)"; \
	    echo "      (CI runs as root, so make installs them there, and .ci/run sets CELLSIM_REQUIRE_OCLGRIND=1:"; \
	    echo "      in CI a missing Oclgrind fails those tests instead of skipping them)"; \
	  fi; \
	fi

test: install tools
	$(BIN)/python -m pytest -q

calibrate: install tools
	$(BIN)/cellsim calibrate

bench: install
	$(BIN)/python perf/run.py

bench-simspeed: install
	$(BIN)/python perf/simspeed.py

bench-gesture: install
	$(BIN)/python perf/gesture.py

bench-face: install
	$(BIN)/python perf/face.py

bench-mocap: install
	$(BIN)/python perf/mocap.py

mocap-tune: install
	$(BIN)/python perf/mocap_tune.py

mocap-features: install
	$(BIN)/python perf/mocap_features.py

estimates: install
	$(BIN)/python perf/estimates.py

bench-cache: install
	$(BIN)/python perf/cache.py

bench-sweep: install
	$(BIN)/python perf/sweep.py

study: install
	$(BIN)/cellsim sweep mocap --set spes=1..16 --out out/study-spes-all
	$(BIN)/cellsim study report out/study-spes-all

paper: install
	$(BIN)/python perf/mocap_paper.py

clean:
	rm -rf $(VENV) out build *.egg-info
