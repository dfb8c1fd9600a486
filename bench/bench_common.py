"""Helpers shared by the benchmark scripts: the machine line, CPU and steal time, percentiles."""
import importlib.metadata
import os
import platform as _platform
import signal
import subprocess
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def machine_line(title):
    """'# title -- date on host: cores, CPU, kernel, Python, numpy, rclpy, RMW, git revision, load'."""
    def cpu_model():
        try:
            for line in open('/proc/cpuinfo'):
                if line.startswith('model name'):
                    return line.split(':', 1)[1].strip()
        except OSError:
            pass
        return _platform.processor() or _platform.machine()

    def version(dist):
        try:
            return importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            return '?'
    try:
        rev = subprocess.run(['git', '-C', str(ROOT), 'describe', '--always', '--dirty'],
                             capture_output=True, text=True, timeout=10).stdout.strip() or '?'
    except (OSError, subprocess.SubprocessError):
        rev = '?'
    load = ' '.join(f'{x:.2f}' for x in os.getloadavg())
    return (f'# {title} -- {time.strftime("%Y-%m-%d %H:%M %Z")} on {_platform.node()}: '
            f'{os.cpu_count()} cores, {cpu_model()}, Linux {_platform.release()}, '
            f'Python {_platform.python_version()}, numpy {np.__version__}, '
            f'rclpy {version("ros-jazzy-rclpy")}, RMW {os.environ.get("RMW_IMPLEMENTATION", "default (Fast DDS)")}, '
            f'git {rev}, load average {load}')


def proc_cpu_seconds(pid):
    """utime + stime (s) of a process from /proc/<pid>/stat (all its threads)."""
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def steal_seconds():
    """Cumulated steal time of this (virtual) machine, all CPUs (s): the hypervisor ran something else."""
    try:
        with open('/proc/stat') as f:
            fields = f.readline().split()
        return int(fields[8]) / os.sysconf('SC_CLK_TCK')
    except (OSError, IndexError, ValueError):
        return float('nan')


def pct(a, q):
    return float(np.percentile(a, q)) if len(a) else float('nan')


def stop_subprocess(proc, log):
    """Ctrl-C a child (kill it if it does not stop in 10 s), close its log; returns its exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    log.close()
    return proc.returncode
