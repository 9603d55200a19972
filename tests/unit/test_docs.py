"""The documentation, checked, so README.md and docs/*.md cannot drift from the code.

- README.md has at most 210 lines, and shows the two commands a newcomer needs.
- Every shell command in a ```sh, ```bash or ```console block (console: the lines after a ``$``
  prompt) is run or checked, by its program. Continuation lines (``\\``) are joined, ``#``
  comments dropped, ``a && b`` checked as two commands and a trailing ``&`` ignored.

  * ``imitation-ros ...`` (also as ``.venv/bin/imitation-ros``): the whole command line must parse
    with the real parser. It is then run for real, in a temporary directory, when it is quick:
    ``--help``, ``experiment fig2a`` with at most 2 runs and T <= 1000, ``experiment fig2b`` with
    1 run of at most 2 methods. Anything longer (``launch``, which needs DDS and ~15 s; the full
    experiments; ``learn`` and ``bag ...`` on bags that do not exist here) runs as
    ``.venv/bin/imitation-ros <command words> --help`` (the parse has checked its flags and values).
  * ``make X``: ``make -n X`` (a dry run) must succeed, so the target exists.
  * ``ros2 run PKG NODE --ros-args ...`` and the nodes' console scripts run directly
    (``em_learner --ros-args ...``): PKG is this package, NODE one of setup.py's console scripts,
    every ``-p name:=value`` a parameter that node declares, with a value (read as YAML, as ROS
    reads it) of the parameter's type and in its range; every ``-r`` remaps ``__ns``/``__node`` or
    a topic of the contract; a ``--params-file`` is a YAML file that exists (an installed one is
    looked up where setup.py installs it from). They are not run: ros2cli cannot be installed here
    and a node would wait for its peers.
  * ``ros2 launch PKG FILE name:=value``: FILE is in launch/, each name a launch argument of
    imitation_ros.ros.system and each value valid for its setting.
  * ``ros2 bag info|play BAG`` and ``ros2 topic echo|hz|list [TOPIC]``: the verb, and the topic is
    one of the contract (in any namespace).
  * ``ros2 param get|describe|set NODE NAME [VALUE]``: NODE one of ours, NAME one of its
    parameters, VALUE valid and (set) the parameter writable there; ``ros2 service call SERVICE
    std_srvs/srv/Trigger``: one of the learner's services; ``ros2 lifecycle get|set em_learner
    [TRANSITION]``: a transition of the lifecycle.
  * ``colcon build|test [--packages-select imitation_ros]`` and ``source install/setup.bash``:
    the verb and the names only.
  * ``python -m benchmarks ...`` (any of this venv's pythons): its ``--help`` runs, every flag is
    in it and every ``--only`` area is a benchmarks/bench_<area>.py.
  * ``python -m pytest ... PATHS``: the paths exist.
  * ``export``/``unset`` of ``ROS_AUTOMATIC_DISCOVERY_RANGE`` or ``ROS_DOMAIN_ID``: a valid value.
  * ``rosbags-convert ...`` (rosbags' converter, in this venv): every ``--flag`` is in its
    ``--help``, and every value of ``--dst-storage``, ``--compress`` and ``--compress-mode`` one
    of the choices it lists there.
  * Any other program fails the test: add a rule here first.

- Every ```python block runs (in a temporary directory).
- The parameters table between ``<!-- parameters: begin -->`` and ``<!-- parameters: end -->`` in
  docs/ros.md equals ``settings.markdown_table()``.
- Every relative link and image in README.md and docs/*.md points to a file that exists, and its
  ``#anchor``, if any, to a heading of that file.

Everything that runs runs with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and the test's own
``ROS_DOMAIN_ID`` (tests/conftest.py), within TIMEOUT seconds, and must exit 0.
"""

from __future__ import annotations

import contextlib
import functools
import io
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from imitation_ros import messages, settings
from imitation_ros.cli.main import COMMANDS, build_parser
from imitation_ros.ros import system
from support import REPO
from support.doc_pages import PAGES, README, SHELL, blocks, prose, shell_commands

README_MAX_LINES = 210
TIMEOUT = 60.0
BIN = Path(sys.executable).parent
PACKAGE = "imitation_ros"
MARKERS = ("<!-- parameters: begin -->", "<!-- parameters: end -->")
#: Parameters a node declares itself, outside the settings table (name -> type).
OWN_PARAMETERS = {"replayer": {"topics": list}}
ROS_VARIABLES = {"ROS_AUTOMATIC_DISCOVERY_RANGE": ("LOCALHOST", "SUBNET", "OFF", "SYSTEM_DEFAULT"),
                 "ROS_DOMAIN_ID": None}
ENV = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
       "ROS_DOMAIN_ID": os.environ.get("ROS_DOMAIN_ID", "63")}


def _collect():
    seen, out = set(), []
    for page in PAGES:
        for block in blocks(page):
            if block.language in SHELL:
                for words in shell_commands(block):
                    if tuple(words) not in seen:
                        seen.add(tuple(words))
                        out.append(pytest.param(words, id=f"{page.name}:{block.line} "
                                                         f"{' '.join(words)[:60]}"))
    return out


COMMAND_CASES = _collect()
PYTHON_CASES = [pytest.param(block, id=f"{block.page.name}:{block.line}")
                for page in PAGES for block in blocks(page) if block.language == "python"]


# -- running -------------------------------------------------------------------------------------
def run(command: list[str], cwd: Path) -> subprocess.CompletedProcess:
    done = subprocess.run(command, cwd=cwd, env=ENV, capture_output=True, text=True,
                          timeout=TIMEOUT, stdin=subprocess.DEVNULL)
    output = done.stdout[-2000:] + done.stderr[-2000:]
    assert done.returncode == 0, f"{shlex.join(command)} exited {done.returncode}:\n{output}"
    return done


@functools.lru_cache(maxsize=None)
def help_text(command: tuple[str, ...]) -> str:
    return run([*command, "--help"], REPO).stdout


def program(word: str) -> str:
    """A program's name, without a .venv/bin/ (or other) directory."""
    return Path(word).name if "/" in word else word


# -- imitation-ros -------------------------------------------------------------------------------
def command_words(argv: list[str]) -> tuple[str, ...]:
    for words, _, _ in sorted(COMMANDS, key=lambda c: -len(c[0])):
        if tuple(argv[:len(words)]) == words:
            return words
    return ()


def parse(argv: list[str]):
    """The real parser's reading of ``argv`` (its error message if it refuses it)."""
    stderr = io.StringIO()
    try:
        with contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(io.StringIO()):
            return build_parser(argv).parse_args(argv)
    except SystemExit as exc:
        pytest.fail(f"imitation-ros {shlex.join(argv)}: exit {exc.code}: {stderr.getvalue()}")


def quick(words: tuple[str, ...], args) -> bool:
    if words == ("experiment", "fig2a"):
        return args.runs <= 2 and args.t_max <= 1000
    if words == ("experiment", "fig2b"):
        return args.runs == 1 and len(args.methods) <= 2
    return False


def check_imitation_ros(argv: list[str], tmp_path: Path) -> None:
    exe = str(BIN / "imitation-ros")
    if "--help" in argv or "-h" in argv:
        run([exe, *argv], tmp_path)
        return
    words = command_words(argv)
    assert words, f"imitation-ros {shlex.join(argv)}: no such command"
    args = parse(argv)
    if quick(words, args):
        run([exe, *argv], tmp_path)
        return
    help_text((exe, *words))     # the command exists and its --help runs


# -- ROS: nodes, launch file, ros2, colcon --------------------------------------------------------
def console_scripts() -> dict[str, str]:
    text = (REPO / "setup.py").read_text()
    return dict(re.findall(r'"([\w-]+) = ([\w.:]+)"', text))


def check_value(node: str, name: str, text: str) -> None:
    own = OWN_PARAMETERS.get(node, {})
    declared = {s.name: s for s in settings.for_node(node)}
    assert name in declared or name in own, f"{node} declares no parameter {name!r}"
    value = yaml.safe_load(text)
    kind = own.get(name) or declared[name].type
    ok = isinstance(value, kind) and not (kind is int and isinstance(value, bool))
    assert ok, f"{node}: {name}:={text} is a {type(value).__name__}, the parameter a " \
               f"{kind.__name__}"
    if name in declared:
        declared[name].check(value)


def check_params_file(path: str) -> None:
    assert path.endswith((".yaml", ".yml")), f"--params-file {path}: not a YAML file"
    if "<" in path:          # a placeholder, such as bags/<run>/params.yaml
        return
    share = f"install/{PACKAGE}/share/{PACKAGE}/"
    if path.startswith(share):
        path = path[len(share):]        # setup.py installs config/*.yaml there
    assert (REPO / path).is_file(), f"--params-file {path}: no such file"


def is_contract_topic(name: str) -> bool:
    name = name.lstrip("/")
    return any(name == topic or name.endswith("/" + topic) for topic in messages.TOPIC_NAMES)


#: Executables that run a node of settings.NODES in another form (the managed learner).
SAME_NODE = {"em_learner_managed": "em_learner"}


def check_node(node: str, args: list[str]) -> None:
    scripts = console_scripts()
    assert node in scripts and node != "imitation-ros", f"{node} is not one of our nodes"
    node = SAME_NODE.get(node, node)
    assert node in settings.NODES, node
    assert not args or args[0] == "--ros-args", f"{node} {shlex.join(args)}: no --ros-args"
    rest = args[1:]
    while rest:
        option, rest = rest[0], rest[1:]
        assert rest, f"{node}: {option} without a value"
        value, rest = rest[0], rest[1:]
        if option == "-p":
            name, sep, text = value.partition(":=")
            assert sep, f"{node}: -p {value}: expected name:=value"
            check_value(node, name, text)
        elif option == "-r":
            source, sep, _ = value.partition(":=")
            assert sep and (source in ("__ns", "__node") or is_contract_topic(source)), \
                f"{node}: -r {value}: remaps neither __ns/__node nor a topic of the contract"
        elif option == "--params-file":
            check_params_file(value)
        else:
            pytest.fail(f"{node}: unknown ROS argument {option}")


def check_launch(args: list[str]) -> None:
    assert args[0] == PACKAGE, f"ros2 launch {args[0]}: not this package"
    assert (REPO / "launch" / args[1]).is_file(), f"no launch file launch/{args[1]}"
    for argument in args[2:]:
        name, sep, text = argument.partition(":=")
        assert sep and name in system.LAUNCH_ARGUMENTS, \
            f"{argument}: the launch file's arguments are {', '.join(system.LAUNCH_ARGUMENTS)}"
        node = next(n for n in system.NODES if name in system.arguments_for(n))
        check_value(node, name, text)


def check_ros2(args: list[str]) -> None:
    verb, rest = args[0], args[1:]
    if verb == "run":
        assert rest[0] == PACKAGE, f"ros2 run {rest[0]}: not this package"
        check_node(rest[1], rest[2:])
    elif verb == "launch":
        check_launch(rest)
    elif verb == "bag":
        assert rest and rest[0] in ("info", "play") and len(rest) >= 2, shlex.join(args)
    elif verb == "topic":
        assert rest and rest[0] in ("echo", "hz", "list"), shlex.join(args)
        for topic in rest[1:2]:
            assert is_contract_topic(topic), f"{topic} is not a topic of the contract"
    elif verb == "param":
        check_param(rest)
    elif verb == "service":
        assert rest[0] == "call" and len(rest) == 3, shlex.join(args)
        assert any(rest[1].lstrip("/") == name or rest[1].endswith("/" + name)
                   for name in messages.SERVICE_NAMES), f"{rest[1]}: not a service of ours"
        assert rest[2] == "std_srvs/srv/Trigger", f"{rest[1]}: a std_srvs/srv/Trigger service"
    elif verb == "lifecycle":
        assert rest[0] in ("get", "set", "list", "nodes"), shlex.join(args)
        if rest[0] != "nodes":
            assert rest[1].rsplit("/", 1)[-1] == "em_learner", f"{rest[1]}: not a managed node"
        if rest[0] == "set":
            assert rest[2] in LIFECYCLE_TRANSITIONS, f"{rest[2]}: not a transition"
    else:
        pytest.fail(f"ros2 {verb}: no rule for it in this test")


#: What ``ros2 lifecycle set NODE TRANSITION`` takes.
LIFECYCLE_TRANSITIONS = ("configure", "activate", "deactivate", "cleanup", "shutdown")


def check_param(args: list[str]) -> None:
    """``ros2 param get|describe NODE NAME`` and ``set NODE NAME VALUE``: NODE (its last name)
    one of ours, NAME a parameter it declares, VALUE valid for it and the parameter writable."""
    assert args[0] in ("get", "set", "describe", "list"), f"ros2 param {shlex.join(args)}"
    node = args[1].rsplit("/", 1)[-1]
    assert node in settings.NODES, f"{args[1]}: not one of our nodes"
    if args[0] == "list":
        return
    name = args[2]
    if args[0] == "set":
        check_value(node, name, args[3])
        assert settings.get(name, node).writable_on(node), f"{node}: {name} is read-only"
    else:
        assert any(s.name == name for s in settings.for_node(node)), f"{node}: no {name}"


def check_colcon(args: list[str]) -> None:
    assert args and args[0] in ("build", "test"), f"colcon {shlex.join(args)}"
    if "--packages-select" in args:
        assert args[args.index("--packages-select") + 1:] == [PACKAGE], shlex.join(args)


# -- python ------------------------------------------------------------------------------------
def benchmark_areas() -> set[str]:
    return {p.stem[len("bench_"):] for p in (REPO / "benchmarks").glob("bench_*.py")}


def check_python(args: list[str]) -> None:
    assert args[:1] == ["-m"] and len(args) >= 2, f"python {shlex.join(args)}: no rule for it"
    module, rest = args[1], args[2:]
    if module == "benchmarks":
        text = help_text((sys.executable, "-m", "benchmarks"))
        for i, word in enumerate(rest):
            if word.startswith("--"):
                assert word.split("=")[0] in text, f"python -m benchmarks: no {word} in --help"
            if word == "--only":
                unknown = set(rest[i + 1].split(",")) - benchmark_areas()
                assert not unknown, f"no benchmark area {unknown}"
    elif module == "pytest":
        skip = False
        for word in rest:
            if skip or word.startswith("-"):
                skip = word in ("-k", "-m")
                continue
            assert (REPO / word.split("::")[0]).exists(), f"pytest {word}: no such path"
    else:
        pytest.fail(f"python -m {module}: no rule for it in this test")


def check_variable(words: list[str]) -> None:
    for assignment in words[1:]:
        name, _, value = assignment.partition("=")
        assert name in ROS_VARIABLES, f"{words[0]} {name}: no rule for it in this test"
        if words[0] == "unset":
            continue
        if ROS_VARIABLES[name] is None:
            assert value.isdigit() and 0 <= int(value) <= 232, f"{name}={value}"
        else:
            assert value in ROS_VARIABLES[name], f"{name}={value}"


def check_rosbags_convert(args: list[str]) -> None:
    text = help_text((str(BIN / "rosbags-convert"),))
    for flag, value in zip(args, [*args[1:], ""]):
        if not flag.startswith("--"):
            continue
        assert re.search(rf"(^|\s){re.escape(flag)}\b", text), \
            f"rosbags-convert: no {flag} in --help"
        if flag in ("--dst-storage", "--compress", "--compress-mode"):
            choices = re.search(rf"{re.escape(flag)} {{([\w,]+)}}", text).group(1).split(",")
            assert value in choices, f"rosbags-convert {flag} {value}: one of {choices}"


# -- the tests -----------------------------------------------------------------------------------
def test_readme_is_short():
    lines = len(README.read_text().splitlines())
    assert lines <= README_MAX_LINES, f"README.md has {lines} lines (at most {README_MAX_LINES})"


def test_readme_shows_the_two_commands():
    shown = [words for block in blocks(README) if block.language in SHELL
             for words in shell_commands(block)]
    assert ["make", "demo"] in shown and ["make", "test"] in shown


def test_every_page_has_commands_to_check():
    assert len(COMMAND_CASES) > 20


@pytest.mark.parametrize("words", COMMAND_CASES)
def test_shell_command(words, tmp_path):
    name, args = program(words[0]), words[1:]
    if name == "imitation-ros":
        check_imitation_ros(args, tmp_path)
    elif name == "make":
        run(["make", "-n", *args], REPO)
    elif name == "ros2":
        check_ros2(args)
    elif name in console_scripts():
        check_node(name, args)
    elif name == "colcon":
        check_colcon(args)
    elif name == "source":
        assert args in (["install/setup.bash"], ["/opt/ros/jazzy/setup.bash"]), shlex.join(words)
    elif re.fullmatch(r"python3?(\.\d+)?", name):
        check_python(args)
    elif name in ("export", "unset"):
        check_variable(words)
    elif name == "rosbags-convert":
        check_rosbags_convert(args)
    else:
        pytest.fail(f"{shlex.join(words)}: no rule for {name!r} in this test (see its docstring)")


@pytest.mark.parametrize("block", PYTHON_CASES)
def test_python_block(block, tmp_path):
    run([sys.executable, "-c", "\n".join(block.lines)], tmp_path)


def test_parameters_table_is_generated():
    text = (REPO / "docs/ros.md").read_text()
    begin, end = MARKERS
    assert text.count(begin) == 1 and text.count(end) == 1, "docs/ros.md: markers missing"
    table = text.split(begin)[1].split(end)[0].strip()
    assert table == settings.markdown_table().strip(), \
        "docs/ros.md's parameters table is stale: put settings.markdown_table() between the markers"


LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def slug(heading: str) -> str:
    """A heading's anchor as GitHub makes it."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def anchors(page: Path) -> set[str]:
    return {slug(line.lstrip("#")) for _, line in prose(page) if re.match(r"#{1,6} ", line)}


@pytest.mark.parametrize("page", PAGES, ids=[p.name for p in PAGES])
def test_relative_links_resolve(page):
    broken = []
    for number, line in prose(page):
        for target in LINK.findall(line):
            if re.match(r"[a-z]+:", target):      # https:, mailto:
                continue
            path, _, anchor = target.partition("#")
            file = (page.parent / path).resolve() if path else page
            if not file.exists():
                broken.append(f"{page.name}:{number}: {target} (no such file)")
            elif anchor and file.suffix == ".md" and anchor not in anchors(file):
                broken.append(f"{page.name}:{number}: {target} (no such heading)")
    assert not broken, "\n".join(broken)
