"""A small progress line on stderr for long work (bags, simulations).

On a terminal the line is redrawn in place; otherwise (CI, pipes) a line is printed every
10% so logs stay short.
"""
import sys
import time


class Progress:
    def __init__(self, label, stream=None, enabled=True):
        self.label = label
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = hasattr(self.stream, 'isatty') and self.stream.isatty()
        self.start = time.monotonic()
        self._last_decile = -1
        self._last_draw = 0.0

    def __call__(self, fraction, text=''):
        if not self.enabled:
            return
        fraction = min(max(float(fraction), 0.0), 1.0)
        elapsed = time.monotonic() - self.start
        if self.tty:
            now = time.monotonic()
            if fraction < 1.0 and now - self._last_draw < 0.1:
                return
            self._last_draw = now
            width = 30
            bar = '#' * int(round(fraction * width))
            self.stream.write(f'\r{self.label} [{bar:<{width}}] {fraction * 100:5.1f}% {text}  {elapsed:6.1f} s\x1b[K')
            if fraction >= 1.0:
                self.stream.write('\n')
        else:
            decile = int(fraction * 10)
            if decile == self._last_decile:
                return
            self._last_decile = decile
            self.stream.write(f'{self.label}: {fraction * 100:3.0f}% {text} ({elapsed:.1f} s)\n')
        self.stream.flush()

    def line(self, text, stream=None):
        """Print one line of text (on ``stream``, default this bar's) without breaking the
        bar: on a terminal the bar is cleared first and drawn again at the next call."""
        out = stream or self.stream
        if self.enabled and self.tty:
            self.stream.write('\r\x1b[K')
            self.stream.flush()
            self._last_draw = 0.0
        out.write(text + '\n')
        out.flush()
