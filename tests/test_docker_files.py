"""docker/compose.yaml and docker/Dockerfile stay consistent with the repository (no Docker needed).

No Docker engine runs here, so the files are checked statically, strictly:

* every service runs ``ros2 run <pkg> <exe>`` where ``<exe>`` is a console-script entry point
  of ``ros2_ws/src/<pkg>/setup.py`` whose module and function exist, and ``--params-file`` is a
  path the image really has: an installed share file that the package's ``data_files`` install
  from an existing file, or a path the Dockerfile copies from the repository;
* all services share one ROS_DOMAIN_ID and a discovery range that reaches the other containers;
  each controller profile starts exactly one controller next to the always-on services; the
  recorder's ``runs/`` is a volume or bind mount;
* the Dockerfile starts FROM ros:jazzy, pip-installs the library, builds ``ros2_ws`` with colcon,
  uses the same pins as ``pyproject.toml`` for what it takes from pip, and its entrypoint sources
  the underlay and the overlay.

The setup.py files are executed with ``setuptools.setup`` replaced by a recorder, so the
entry points and data files are exactly what colcon would install.
"""
import ast
import os
import posixpath
import re
import runpy
import shlex
import sys
from pathlib import Path

import pytest
import tomllib
import yaml

ROOT = Path(__file__).resolve().parents[1]
DOCKER = ROOT / "docker"
COMPOSE = DOCKER / "compose.yaml"
DOCKERFILE = DOCKER / "Dockerfile"
SRC_WS = ROOT / "ros2_ws" / "src"

ALWAYS_ON = ("plant_sim", "state_estimator", "bag_recorder", "live_view")
CONTROLLER_PROFILES = {"adaptive": "adaptive_controller", "pd": "pd_controller"}
EXPECTED = {  # service -> (package, executable)
    "plant_sim": ("rvd_ros", "compose"),           # plant_sim with the scene_publisher composed into it
    "live_view": ("rvd_ros", "live_view"),
    "state_estimator": ("rvd_ros", "state_estimator"),
    "bag_recorder": ("rvd_ros", "bag_recorder"),
    "adaptive_controller": ("rvd_ros", "adaptive_controller"),
    "pd_controller": ("rvd_example_pd", "pd_controller"),
}


# --- parsing helpers ------------------------------------------------------------------------

def compose():
    return yaml.safe_load(COMPOSE.read_text())


def services():
    return compose()["services"]


def dockerfile_instructions():
    """[(INSTRUCTION, argument text)] with continuation lines joined and comments dropped."""
    lines = [ln for ln in DOCKERFILE.read_text().splitlines() if not ln.lstrip().startswith("#")]
    text = re.sub(r"\\\s*\n", " ", "\n".join(lines))
    out = []
    for ln in text.splitlines():
        if ln.strip():
            instr, _, rest = ln.strip().partition(" ")
            out.append((instr.upper(), rest.strip()))
    return out


def image_workspace():
    """Where the Dockerfile runs ``colcon build`` (the ``cd`` before it, else WORKDIR)."""
    workdir = "/"
    for instr, arg in dockerfile_instructions():
        if instr == "WORKDIR":
            workdir = posixpath.join(workdir, arg)
        if instr == "RUN" and "colcon build" in arg:
            m = re.search(r"cd\s+(\S+)\s*&&[^&]*colcon build", arg)
            return posixpath.normpath(posixpath.join(workdir, m.group(1))) if m else workdir
    raise AssertionError("the Dockerfile never runs colcon build")


def copy_map():
    """{image path: repository path} of the Dockerfile's COPY instructions (relative to WORKDIR)."""
    workdir, out = "/", {}
    for instr, arg in dockerfile_instructions():
        if instr == "WORKDIR":
            workdir = posixpath.join(workdir, arg)
        elif instr == "COPY":
            parts = [p for p in shlex.split(arg) if not p.startswith("--")]
            *srcs, dest = parts
            dest = posixpath.join(workdir, dest)
            for s in srcs:  # a directory's contents go into dest; a file into dest/ or as dest
                if (ROOT / s).is_file() and dest.endswith("/"):
                    target = posixpath.join(dest, posixpath.basename(s))
                else:
                    target = dest
                out[posixpath.normpath(target)] = ROOT / s
    return out


_SETUP_CACHE = {}


def setup_kwargs(pkg):
    """The keyword arguments ``ros2_ws/src/<pkg>/setup.py`` passes to setup()."""
    if pkg in _SETUP_CACHE:
        return _SETUP_CACHE[pkg]
    path = SRC_WS / pkg / "setup.py"
    assert path.is_file(), f"package {pkg!r} has no {path.relative_to(ROOT)} (not written yet?)"
    import setuptools
    captured = {}
    real, cwd, argv = setuptools.setup, os.getcwd(), sys.argv
    setuptools.setup = lambda **kw: captured.update(kw)
    try:
        os.chdir(path.parent)
        sys.argv = [str(path), "--name"]
        runpy.run_path(str(path), run_name="__main__")
    finally:
        setuptools.setup, sys.argv = real, argv
        os.chdir(cwd)
    assert captured, f"{path} never called setup()"
    _SETUP_CACHE[pkg] = captured
    return captured


def console_scripts(pkg):
    """{executable: 'module:function'} from setup.py's entry_points (and its text, as written)."""
    eps = setup_kwargs(pkg).get("entry_points", {})
    entries = eps.get("console_scripts", []) if isinstance(eps, dict) else []
    out = {}
    for e in entries:
        name, _, target = e.partition("=")
        out[name.strip()] = target.strip()
    text = (SRC_WS / pkg / "setup.py").read_text()
    for name in out:  # the entry is written in the file, not produced by some indirection
        assert re.search(rf"['\"]\s*{re.escape(name)}\s*=", text), (pkg, name)
    return out


def installed_files(pkg):
    """{install-relative destination path: source Path} of setup.py's data_files."""
    out = {}
    for dest, srcs in setup_kwargs(pkg).get("data_files", []):
        for s in srcs:
            out[posixpath.join(dest, posixpath.basename(s))] = SRC_WS / pkg / s
    return out


def ros2_run(service):
    """(package, executable, argument list) of a service's ``ros2 run`` command."""
    cmd = services()[service]["command"]
    argv = shlex.split(cmd) if isinstance(cmd, str) else [str(a) for a in cmd]
    assert argv[:2] == ["ros2", "run"], f"{service}: command must start with 'ros2 run', got {argv[:3]}"
    return argv[2], argv[3], argv[4:]


def image_path_to_repo(path, pkg_hint=None):
    """The repository file an image path holds, or an AssertionError saying why there is none."""
    ws = image_workspace()
    m = re.fullmatch(rf"{re.escape(ws)}/install/([^/]+)/share/([^/]+)/(.+)", path)
    if m:
        pkg, pkg2, rel = m.groups()
        assert pkg == pkg2, f"{path}: merged-install layout not used by colcon's default"
        installed = installed_files(pkg)
        key = posixpath.join("share", pkg, rel)
        assert key in installed, f"{path}: {pkg}/setup.py data_files do not install {key} (has {sorted(installed)})"
        return installed[key]
    for image_dir, repo in sorted(copy_map().items(), key=lambda kv: -len(kv[0])):
        if path == image_dir or path.startswith(image_dir.rstrip("/") + "/"):
            return repo / path[len(image_dir):].lstrip("/")
    raise AssertionError(f"{path}: neither installed by colcon nor copied by the Dockerfile")


# --- compose ------------------------------------------------------------------------------

def test_compose_has_the_expected_services():
    assert set(EXPECTED) <= set(services()), sorted(services())


@pytest.mark.parametrize("service", list(EXPECTED))
def test_service_runs_a_declared_console_script(service):
    pkg, exe, _ = ros2_run(service)
    assert (pkg, exe) == EXPECTED[service]
    scripts = console_scripts(pkg)
    assert exe in scripts, f"{pkg}/setup.py declares no console script {exe!r} (has {sorted(scripts)})"
    module, _, func = scripts[exe].partition(":")
    mod_file = SRC_WS / pkg / (module.replace(".", "/") + ".py")
    assert mod_file.is_file(), f"{exe} -> {scripts[exe]}: no {mod_file.relative_to(ROOT)}"
    defs = {n.name for n in ast.parse(mod_file.read_text()).body if isinstance(n, ast.FunctionDef)}
    assert func in defs, f"{mod_file.relative_to(ROOT)} defines no function {func!r}"
    assert (SRC_WS / pkg / "package.xml").is_file() and (SRC_WS / pkg / "resource" / pkg).is_file()


@pytest.mark.parametrize("service", list(EXPECTED))
def test_service_params_file_exists_where_the_image_has_it(service):
    pkg, _, args = ros2_run(service)
    assert "--ros-args" in args
    ros_args = args[args.index("--ros-args") + 1:]
    assert "--params-file" in ros_args, f"{service}: no --params-file"
    path = ros_args[ros_args.index("--params-file") + 1]
    repo_file = image_path_to_repo(path)
    assert repo_file.is_file(), f"{service}: {path} comes from {repo_file}, which does not exist"
    params = yaml.safe_load(repo_file.read_text())
    assert isinstance(params, dict) and any("ros__parameters" in (v or {}) for v in params.values()), repo_file
    pairs = [ros_args[i + 1] for i, a in enumerate(ros_args[:-1]) if a == "-p"]
    if service in ("plant_sim", "live_view"):   # the clock source (wall time), and a view that reads stamps only
        assert "use_sim_time:=true" not in pairs, f"{service} must not follow /clock"
    else:
        assert "use_sim_time:=true" in pairs, f"{service}: needs -p use_sim_time:=true"


def node_services():
    """The services that run a node (``ros2 run``), without the one-shot keystore maker."""
    return {n: s for n, s in services().items() if str(s.get("command", "")).lstrip().startswith("ros2 run")}


def test_one_domain_and_a_discovery_range_that_reaches_the_other_containers():
    domains, ranges = set(), set()
    for name, svc in node_services().items():
        env = svc.get("environment", {})
        if isinstance(env, list):
            env = dict(e.split("=", 1) for e in env)
        assert env.get("ROS_DOMAIN_ID"), f"{name}: no ROS_DOMAIN_ID"
        domains.add(str(env["ROS_DOMAIN_ID"]))
        rng = env.get("ROS_AUTOMATIC_DISCOVERY_RANGE")
        host = svc.get("network_mode") == "host"
        assert rng == "SUBNET" or (host and rng == "LOCALHOST"), \
            f"{name}: range {rng!r} with network_mode {svc.get('network_mode')!r}"
        ranges.add((rng, host))
    assert len(domains) == 1, domains
    assert len(ranges) == 1, ranges


def test_each_controller_profile_runs_exactly_one_controller():
    svcs = node_services()
    for name in ALWAYS_ON:
        assert not svcs[name].get("profiles"), f"{name} must run in every profile"
    for profile, controller in CONTROLLER_PROFILES.items():
        assert svcs[controller].get("profiles") == [profile], controller
        active = [n for n, s in svcs.items() if not s.get("profiles") or profile in s["profiles"]]
        controllers = [n for n in active if ros2_run(n)[1].endswith("controller")]
        assert controllers == [controller], (profile, controllers)
        assert set(ALWAYS_ON) <= set(active)


def test_recorder_writes_runs_to_a_volume_or_bind_mount():
    doc = compose()
    rec = doc["services"]["bag_recorder"]
    runs = posixpath.join(rec.get("working_dir", "/ws"), "runs")
    mounts = []
    for v in rec.get("volumes", []):
        if isinstance(v, str):
            src, _, rest = v.partition(":")
            mounts.append((src, rest.split(":")[0]))
        else:
            mounts.append((v.get("source"), v.get("target")))
    src = dict((t, s) for s, t in mounts).get(runs)
    assert src, f"bag_recorder mounts nothing at {runs} (mounts {mounts})"
    if src.startswith((".", "/", "~")):
        assert (COMPOSE.parent / src).resolve() == ROOT / "runs", src
    else:
        assert src in (doc.get("volumes") or {}), f"named volume {src!r} is not declared"


def test_compose_builds_the_image_from_the_repository():
    builds = [s["build"] for s in services().values() if "build" in s]
    assert builds, "no service builds the image"
    for b in builds:
        ctx = (COMPOSE.parent / b["context"]).resolve()
        assert ctx == ROOT and (ctx / b.get("dockerfile", "Dockerfile")).resolve() == DOCKERFILE
    assert len({s.get("image") for s in services().values()}) == 1


@pytest.mark.parametrize("profile,controller", [("adaptive", "adaptive"), ("pd", "pd")])
def test_compose_runs_the_processes_of_the_run_description(profile, controller):
    """Each profile's node services are exactly RunDescription(...).processes() (standalone recorder and view)."""
    from rvd.params.scenario import ScenarioConfig
    from rvd.system.description import RunDescription

    desc = RunDescription(ScenarioConfig(), controller=controller, record=True, recorder_placement="standalone",
                          view=True, view_placement="standalone")
    expected = {(p.package, p.executable, p.args) for p in desc.processes()}
    active = {n for n, s in node_services().items() if not s.get("profiles") or profile in s["profiles"]}
    got = {(pkg, exe, tuple(a for a in args[:args.index("--ros-args")]))
           for pkg, exe, args in (ros2_run(n) for n in active)}
    assert got == expected, (profile, got ^ expected)


# --- DDS-Security (SROS2) ------------------------------------------------------------------------

POLICY = DOCKER / "security" / "policy.xml"
INTERFACES = ROOT / "docs" / "interfaces.md"
NODE_ENCLAVE = {"plant_sim": "/rvd/plant_sim", "state_estimator": "/rvd/state_estimator",
                "adaptive_controller": "/rvd/adaptive_controller", "pd_controller": "/rvd/pd_controller",
                "bag_recorder": "/rvd/bag_recorder", "live_view": "/rvd/live_view",
                "scene_publisher": "/rvd/plant_sim"}       # composed into the plant's process: its enclave


def policy_permissions():
    """{enclave: {'publish': set, 'subscribe': set, 'reply': set, 'nodes': set}} of security/policy.xml."""
    import xml.etree.ElementTree as ET
    root = ET.parse(POLICY).getroot()
    assert root.tag == "policy" and root.get("version") == "0.2.0"
    out = {}
    for enclave in root.find("enclaves"):
        perms = out.setdefault(enclave.get("path"), {"publish": set(), "subscribe": set(), "reply": set(),
                                                     "nodes": set()})
        for profile in enclave.iter("profile"):
            assert profile.get("ns") == "/", profile.get("node")
            perms["nodes"].add(profile.get("node"))
            for topics in profile.findall("topics"):
                for kind in ("publish", "subscribe"):
                    if topics.get(kind) == "ALLOW":
                        perms[kind] |= {t.text for t in topics.findall("topic")}
                    assert topics.get(kind) in (None, "ALLOW"), "the policy only allows"
            for svcs in profile.findall("services"):
                if svcs.get("reply") == "ALLOW":
                    perms["reply"] |= {t.text for t in svcs.findall("service")}
    return out


def documented_topics():
    """{topic: publisher node} from the QoS table of docs/interfaces.md (the one list of the topics)."""
    rows = re.findall(r"^\| `(/[^`]+)` \| [^|]+ \| ([a-z_]+) \|", INTERFACES.read_text(), re.M)
    assert rows, "no topic table in docs/interfaces.md"
    return dict(rows)


def _allowed(patterns, topic):
    import fnmatch
    return any(fnmatch.fnmatchcase(topic, p) for p in patterns)


def test_security_policy_covers_every_documented_topic_with_its_publisher_only():
    perms = policy_permissions()
    topics = documented_topics()
    from rvd.wire.names import TOPIC_TYPES
    assert set(topics) == set(TOPIC_TYPES), "docs/interfaces.md and rvd.wire list different topics"
    for topic, publisher in topics.items():
        owners = {e for e, p in perms.items() if _allowed(p["publish"], topic)}
        allowed = {NODE_ENCLAVE[publisher]} | ({NODE_ENCLAVE["pd_controller"]} if publisher == "adaptive_controller"
                                               else set())
        assert owners == allowed, f"{topic}: published by {sorted(owners)}, documented {sorted(allowed)}"
        assert _allowed(perms["/rvd/bag_recorder"]["subscribe"], topic), f"the recorder cannot record {topic}"
    assert {e for e, p in perms.items() if "/rvd/wrench_cmd" in p["publish"]} == \
        {"/rvd/adaptive_controller", "/rvd/pd_controller"}
    for topic in ("/clock", "/rvd/relative/truth"):
        assert {e for e, p in perms.items() if topic in p["publish"]} == {"/rvd/plant_sim"}, topic


def test_security_policy_lets_each_node_take_its_inputs_and_serve_its_services():
    perms = policy_permissions()
    inputs = {"plant_sim": {"/rvd/wrench_cmd", "/rvd/controller/status", "/rvd/estimator/status"},
              "state_estimator": {"/rvd/relative/truth", "/clock"},
              "adaptive_controller": {"/rvd/relative/estimate", "/rvd/target/odom", "/clock"},
              "pd_controller": {"/rvd/relative/estimate", "/rvd/target/odom", "/clock"}}
    for node, topics in inputs.items():
        p = perms[NODE_ENCLAVE[node]]
        assert node in p["nodes"] and topics <= p["subscribe"], (node, topics - p["subscribe"])
        assert {"/rosout", "/parameter_events"} <= p["publish"] and "~/get_parameters" in p["reply"], node
    assert {"~/enable", "~/reset", "~/change_state"} <= perms["/rvd/adaptive_controller"]["reply"]
    assert "~/reset" in perms["/rvd/state_estimator"]["reply"]
    assert {"bag_recorder", "bag_recorder_io"} <= perms["/rvd/bag_recorder"]["nodes"]


def test_compose_enables_security_with_one_setting_and_an_enclave_per_node():
    perms = policy_permissions()
    for name, svc in node_services().items():
        _, exe, args = ros2_run(name)
        ros_args = args[args.index("--ros-args") + 1:]
        enclave = ros_args[ros_args.index("--enclave") + 1]
        assert enclave == NODE_ENCLAVE[name] and enclave in perms, (name, enclave)
        env = svc["environment"]
        assert env["ROS_SECURITY_ENABLE"] == "${RVD_SECURITY:-false}" and env["ROS_SECURITY_STRATEGY"] == "Enforce"
        assert env["ROS_SECURITY_KEYSTORE"] == "/keystore"
        assert any(str(v).startswith("keystore:") for v in svc["volumes"]), name
        assert svc["depends_on"]["keystore"]["condition"] == "service_completed_successfully", name
    keystore = services()["keystore"]["command"]
    assert "ros2 security generate_artifacts -k /keystore -p /ws/docker/security/policy.xml" in keystore
    assert image_path_to_repo("/ws/docker/security/policy.xml") == POLICY


# --- Dockerfile ----------------------------------------------------------------------------

def test_dockerfile_from_ros_jazzy():
    froms = [a for i, a in dockerfile_instructions() if i == "FROM"]
    assert froms and froms[0].split()[0] == "ros:jazzy"


def test_dockerfile_copies_existing_paths_and_builds_the_workspace_with_colcon():
    for image_path, repo in copy_map().items():
        assert repo.exists(), f"COPY source {repo} is missing"
    ws = image_workspace()
    assert copy_map().get(posixpath.join(ws, "src")) == SRC_WS, "ros2_ws/src is not copied to the workspace"
    runs = [a for i, a in dockerfile_instructions() if i == "RUN"]
    colcon = [a for a in runs if "colcon build" in a]
    assert colcon and "/opt/ros/jazzy/setup" in colcon[0]


def _pip_installs():
    runs = [a for i, a in dockerfile_instructions() if i == "RUN"]
    return [a for a in runs if re.search(r"\bpip3?\s+install\b", a)]


def test_dockerfile_dependencies_match_pyproject():
    pins = {}
    for dep in tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]:
        name, _, ver = dep.partition("==")
        pins[name.strip().lower()] = ver.strip()
    pip = " ".join(_pip_installs())
    assert _pip_installs() and all("--break-system-packages" in a for a in _pip_installs())
    from_apt = {"numpy": "python3-numpy", "scipy": "python3-scipy", "pyyaml": "python3-yaml",
                "matplotlib": "python3-matplotlib"}
    for name in pins:             # every dependency of the library: from apt, or pinned as in pyproject.toml
        if name not in from_apt:
            assert f"{name}=={pins[name]}" in pip.split(), f"{name} must be pinned as in pyproject.toml ({pins[name]})"
    apt = " ".join(a for i, a in dockerfile_instructions() if i == "RUN" and "apt-get install" in a)
    for pkg in ("python3-numpy", "python3-scipy", "python3-yaml", "python3-matplotlib"):
        assert pkg in apt.split(), pkg
    # the rvd library itself: pip install of the directory holding pyproject.toml and src/
    libs = [tok for a in _pip_installs() for tok in a.split() if tok.startswith("/")]
    assert any(copy_map().get(posixpath.join(p, "pyproject.toml")) == ROOT / "pyproject.toml" and
               copy_map().get(posixpath.join(p, "src")) == ROOT / "src" for p in libs), libs


def test_dockerfile_entrypoint_sources_underlay_and_overlay():
    instr = dockerfile_instructions()
    ep = [a for i, a in instr if i == "ENTRYPOINT"]
    assert ep
    text = " ".join(a for i, a in instr if i == "RUN")
    script = yaml.safe_load(ep[-1])[0] if ep[-1].startswith("[") else ep[-1].split()[0]
    assert script in text, f"entrypoint {script} is not written by the Dockerfile"
    assert "source /opt/ros/jazzy/setup.bash" in text
    assert f"source {image_workspace()}/install/setup.bash" in text
    assert 'exec "$@"' in text

