"""``wavebias process`` gives the same bytes as before the package layout moved (issue 17).

The first 8 minutes of each bag in ``bags/`` are processed with its ``config/<name>.yaml``
(the spectrum window shortened to 120 s, so that spectra, tilt responses and bias
predictions are in the output) and every output message -- topic, log time and bytes, in
file order -- is hashed with the ``mcap`` library's reader (an oracle independent of the
repository's bag code). The digests were recorded with the code of commit c417330, before the
move: a change in any message of the suite's outputs fails this test. A deliberate change of
behaviour must say so and record the new digests (run this file's ``digests()``).

(A freshly simulated bag is not used: ``wavebias simulate`` does not give the same bytes
from run to run for ``adcp/pings``, ``truth/spectrum`` and ``truth/bias``.)
"""
import hashlib
import os
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
SECONDS = 480.0

# recorded with the code of c417330 (before the layout move); issue 15 (the attitude error
# budget) then added the fields attitude_uncertainty_u/v to wavebias/profile/bias, and only
# that topic's bytes changed (every other topic's, and the bias profile's existing fields, were
# compared with the code before it: identical); issue 16 item 6 (data-quality screening) then
# added the uint8 field flags to wavebias/profile/attitude_corrected and .../bias_corrected and
# the qc_* keys to the correction node's diagnostics: every message, field and key besides them
# was compared with the code before it (main at 102c8bc): identical, and every flag is 0.
# Issue 15's accelerometer-bias states (and the magnetometer's linearisation at the predicted
# field) then changed the AHRS's outputs, and with them every output downstream, deliberately
# (docs/ahrs.md: the default bag's figures before and after); the message counts are the same.
# Issue 16's per-direction encounter mapping and the measured speed through the water (used by
# the spectrum and correction nodes; its new output wavebias/speed_through_water) then changed
# the spectra, predictions and profiles deliberately (docs/spectrum.md). Recorded again with
# that code. Issue 16 item 3 then gave bags/asv_down.mcap platform_current_* in its 9
# truth/sea_state messages (an input, copied to the output): asv_down's digest without
# truth/sea_state is the same as with the bag before (checked with main at 0fe41c0); no node
# output changed. The spectrum node then took the measured speed to 1 cm/s (live = offline:
# its last digits depend on the live stand-in predictions), which moves the spectra and what
# follows them slightly: recorded again. The correction node's spectral tail (spectrum_tail,
# issue 16: the f^-5 tail above the band a subsurface platform's heave resolves) then changed
# the bias predictions of float_up and auv_propelled deliberately (float_up's prediction error
# 8.7% -> 4.4%, docs/correction.md); asv_down, whose band reaches f_max, is unchanged.
# The predictor then kept the components carrying all but 1e-4 of the Stokes drift instead of
# those above 1e-5 of the variance (`WaveField.strongest`, 2026-12-20): every bias prediction,
# and the bias-corrected profiles, moved deliberately (the cut had dropped the high frequencies'
# Stokes drift: a narrow 14-s swell's bias was predicted 6% low). Recorded again.
DIGESTS = {
    'asv_down': ('edec609dd42ffd137c81ad0492dbf3055146b7e4d0075c80f58891bef8f1a5a2', 53330),
    'float_up': ('e610355d4640e27d90cedc3c89af5209c7cbb37c45932ed3ea7dab86677a57e2', 52850),
    'auv_propelled': ('7baa63eed94ac11d44b93bf68f001f7e7c64fdf5eec39134678eec4423bb2168', 58622),
}


def _imports():
    try:
        from wavebias_ros.ros.bag.bagfile import BagReader, BagWriter
        from wavebias_ros.ros.nodes.suite import process_bag
    except ImportError:  # the layout before issue 17, to record the digests
        from wavebias_ros.ros.bag import BagReader, BagWriter
        from wavebias_ros.ros.suite import process_bag
    return BagReader, BagWriter, process_bag


def _digest(path):
    from mcap.reader import make_reader
    h = hashlib.sha256()
    n = 0
    with open(path, 'rb') as fh:
        for _, channel, msg in make_reader(fh).iter_messages(log_time_order=False):
            h.update(channel.topic.encode() + b'\0' + msg.log_time.to_bytes(8, 'little')
                     + len(msg.data).to_bytes(8, 'little') + msg.data)
            n += 1
    return h.hexdigest(), n


def _process(name, tmp):
    BagReader, BagWriter, process_bag = _imports()
    reader = BagReader(ROOT / 'bags' / f'{name}.mcap')
    cut = os.path.join(tmp, f'{name}_in.mcap')
    with BagWriter(cut) as w:
        for topic, type_name in reader.topics().items():
            w.add_topic(topic, type_name)
        t0 = None
        for record in reader.messages():
            topic, t_ns, raw = record[0], record[2], record[3]
            t0 = t_ns if t0 is None else t0
            if t_ns - t0 > SECONDS * 1e9:
                break
            w.write(topic, raw, t_ns)
    with open(ROOT / 'config' / f'{name}.yaml') as fh:
        doc = yaml.safe_load(fh)
    doc['spectrum_node']['ros__parameters'].update(window_s=120.0, update_s=30.0)
    params = os.path.join(tmp, f'{name}.yaml')
    with open(params, 'w') as fh:
        yaml.safe_dump(doc, fh)
    out = os.path.join(tmp, f'{name}_out.mcap')
    counts = process_bag(cut, out, params)
    return out, counts


def digests(tmp):
    return {name: _digest(_process(name, tmp)[0]) for name in DIGESTS}


@pytest.mark.parametrize('name', sorted(DIGESTS))
def test_process_output_bytes_unchanged(name, tmp_path):
    out, counts = _process(name, str(tmp_path))
    assert counts['spectrum_node']['published'] > 0     # spectra and bias predictions are covered
    assert _digest(out) == DIGESTS[name]


if __name__ == '__main__':
    import sys
    import tempfile
    print(digests(tempfile.mkdtemp() if len(sys.argv) < 2 else sys.argv[1]))
