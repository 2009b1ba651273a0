# Two commands on a fresh machine: `make demo` and `make test`. Both set up .venv when needed.
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: setup test lint demo bench clean app app-setup ros-setup

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	# torch first: 2.13.0 is the CPU build on this machine's disk; the package's range then installs nothing more.
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

setup: $(STAMP)

# pytest exits 5 when it collected no tests; that must fail, not pass silently.
test: $(STAMP)
	@$(PY) -m pytest $(PYTEST_ARGS); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests" >&2; exit 1; fi; exit $$rc

# ruff from the dev extra (the venv's own, at the version pyproject.toml names); rules in [tool.ruff].
lint: $(STAMP)
	$(VENV)/bin/ruff check .

demo: $(STAMP)
	$(VENV)/bin/langservo demo

bench: $(STAMP)
	$(PY) bench/segmentation.py
	$(PY) bench/control.py
	$(PY) bench/sim.py

# The web page (optional extra). app-setup also installs what its browser tests drive: Playwright on
# Debian's Chromium (`playwright install` cannot download a browser here); apt needs root.
app-setup: $(STAMP)
	$(PY) -m pip install --quiet -e '.[app,app-test]'
	@test -x /usr/bin/chromium || { apt-get update -qq && apt-get install -y -qq chromium; }

app: $(STAMP)
	$(PY) -m pip install --quiet -e '.[app]'
	$(VENV)/bin/langservo app

# ROS 1 from Debian 12 (docs/ros.md), made visible to the venv by a .pth file (appended to sys.path, so
# the venv's own numpy/opencv still come first). Needs root (CI runs as root); `make test` works without it.
ROS_DEBS := ros-core python3-rospy python3-rostopic python3-rosservice python3-roslaunch python3-rosbag \
	python3-sensor-msgs python3-geometry-msgs python3-std-msgs python3-std-srvs
ros-setup: $(STAMP)
	apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $(ROS_DEBS)
	echo /usr/lib/python3/dist-packages > $$($(PY) -c 'import sysconfig; print(sysconfig.get_path("purelib"))')/langservo_ros_dist.pth
	$(PY) -c 'import rospy, sensor_msgs.msg, geometry_msgs.msg, std_srvs.srv; print("rospy", rospy.__file__)'

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
