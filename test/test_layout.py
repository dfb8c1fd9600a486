"""The package layout (README, Layout): each floor imports only the floors below it, the core
never imports ROS, and every topic name is written once, in ``ros/wire/topics.py``.

Read from the source with ``ast`` and ``tokenize`` (nothing is imported), so the test is
fast and sees imports inside functions too.
"""
import ast
import io
import tokenize
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / 'wavebias_ros'

# floor of each part; a module may import its own floor and the floors below
FLOORS = {'core': 0, 'ros.wire': 1, 'ros.bag': 2, 'ros.nodes': 3, 'ros.tools': 4, 'cli': 5}
ROS_PACKAGES = ('rclpy', 'rcl_interfaces', 'std_msgs', 'sensor_msgs', 'geometry_msgs', 'nav_msgs',
                'diagnostic_msgs', 'rosgraph_msgs', 'builtin_interfaces', 'foxglove')


def _part(module):
    """'wavebias_ros.ros.bag.replay' -> 'ros.bag'; core modules -> 'core'."""
    parts = module.split('.')[1:]
    if parts and parts[0] == 'cli':
        return 'cli'
    if len(parts) >= 2 and parts[0] == 'ros':
        return 'ros.' + parts[1]
    if parts and parts[0] == 'ros':
        return 'ros.wire'  # the ros package's face: nothing in it
    return 'core'


def _modules():
    for path in sorted(PKG.rglob('*.py')):
        rel = path.relative_to(PKG.parent).with_suffix('')
        parts = list(rel.parts)
        is_pkg = parts[-1] == '__init__'
        if is_pkg:
            parts = parts[:-1]
        yield path, '.'.join(parts), is_pkg


def _imports(path, module, is_pkg):
    """Absolute names of what ``path`` imports (the package's own modules resolved)."""
    tree = ast.parse(path.read_text())
    package = module if is_pkg else module.rsplit('.', 1)[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split('.')
                base = base[:len(base) - (node.level - 1)]
                target = '.'.join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            yield target
            for a in node.names:
                yield f'{target}.{a.name}'


def test_each_floor_imports_only_the_floors_below():
    wrong = []
    for path, module, is_pkg in _modules():
        mine = _part(module)
        for name in _imports(path, module, is_pkg):
            if name.split('.')[0] in ROS_PACKAGES and mine == 'core':
                wrong.append(f'{module} imports {name} (the core never imports ROS)')
            if not name.startswith('wavebias_ros.'):
                continue
            theirs = _part(name)
            if FLOORS[theirs] > FLOORS[mine]:
                wrong.append(f'{module} ({mine}) imports {name} ({theirs}): an arrow back up')
    assert not wrong, '\n'.join(wrong)


def test_every_topic_name_is_written_once():
    from wavebias_ros.ros.wire import topics
    names = {v for k, v in vars(topics).items() if k.isupper() and isinstance(v, str)}
    # string literals that equal a topic name but are not one
    not_topics = {('ros/nodes/correction_processor.py', "'pressure'")}  # the depth's source label
    found = []
    for path in sorted(list((PKG / 'ros').rglob('*.py')) + list((PKG / 'cli').rglob('*.py'))):
        if path.name == 'topics.py':
            continue
        rel = str(path.relative_to(PKG))
        for tok in tokenize.generate_tokens(io.StringIO(path.read_text()).readline):
            if tok.type == tokenize.STRING and tok.string[:1] in '\'"' and tok.string[1:-1] in names \
                    and (rel, tok.string) not in not_topics:
                found.append(f'{rel}:{tok.start[0]}: {tok.string}')
    assert not found, 'topic names outside ros/wire/topics.py:\n' + '\n'.join(found)


def test_every_topic_is_documented():
    from wavebias_ros.ros.wire import topics
    text = (PKG.parent / 'docs' / 'interfaces.md').read_text()
    names = [v for k, v in vars(topics).items() if k.isupper() and isinstance(v, str)]
    missing = [n for n in names if f'`{n}`' not in text and f'`/{n.lstrip("/")}`' not in text]
    assert not missing, f'not in docs/interfaces.md: {missing}'
