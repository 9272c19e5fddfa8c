"""FACS action units and the six universal expressions in terms of the rig's controls.

Muscle names are those of :func:`prototype.rig_placement.rig_from_landmarks`; ``_LR`` below means both
sides (``name_L`` and ``name_R``). Values are contractions / control values at AU intensity 1
("E" in FACS terms). The table was tuned by rendering each AU on the default prototype and the
ICT head and looking at it, and the brow, cheek, chin and lip-corner muscles' placement against
ICT-FaceKit's scan-derived shapes (``benchmarks/bench_ict_expressions.py``: magnitude-weighted
cosine AU1 0.77, AU2 0.70, AU4 0.78, AU6 0.66, AU12 0.70, AU15 0.76, AU17 0.62, AU27 0.86, AU45 0.78).

====  =======================  ====================================================================
AU    FACS name                controls (weight)
====  =======================  ====================================================================
AU1   inner brow raiser        frontalis_inner_LR 1.0, secondary_frontalis_LR 0.3
AU2   outer brow raiser        frontalis_outer_LR 1.0, frontalis_major_LR 0.6
AU4   brow lowerer             lateral_corrugator_LR 1.0, depressor_supercilii_LR 0.8, procerus 1.0
AU5   upper lid raiser         lid_raise_LR 1.0 (levator palpebrae)
AU6   cheek raiser             orbicularis_oculi_LR 1.0, lid_tighten_LR 0.2
AU7   lid tightener            lid_tighten_LR 1.0
AU9   nose wrinkler            levator_labii_superioris_alaeque_nasi_LR 1.0, procerus 0.6
AU10  upper lip raiser         levator_labii_superioris_LR 1.0, zygomatic_minor_LR 0.3
AU12  lip corner puller        zygomatic_major_LR 1.0
AU14  dimpler                  buccinator_LR 1.0
AU15  lip corner depressor     depressor_anguli_oris_LR 1.0
AU16  lower lip depressor      depressor_labii_inferioris_LR 1.0, minor_angular_depressor_LR 0.5
AU17  chin raiser              mentalis_LR 1.0
AU18  lip pucker               orbicularis_oris 1.0
AU20  lip stretcher            risorius_LR 1.0
AU22  lip funneler             orbicularis_oris 0.8, depressor_labii_inferioris_LR 0.5,
                               levator_labii_superioris_LR 0.8 (the pucker's forward pull with
                               the lips held apart: ICT's mouthFunnel, upper lip 3 mm up,
                               lower 4 down; the depressor at 1.0 folded 2 more triangles by
                               the corners under jawOpen on a real scan)
AU23  lip tightener            orbicularis_oris 0.5, buccinator_LR 0.2
AU24  lip pressor              mentalis_LR 0.6 (our sphincter puckers: the chin pushing the
                               lower lip up against the upper, as ICT's mouthPress)
AU25  lips part                depressor_labii_inferioris_LR 0.4, jaw_open 0.08
AU26  jaw drop                 jaw_open 0.45
AU27  mouth stretch            jaw_open 1.0
AU29  jaw thrust               jaw_forward 1.0
AU43  eyes closed              blink_LR 1.0
AU45  blink                    blink_LR 1.0
AU46  wink                     blink_R 1.0
AU61  eyes turn left           gaze_yaw 0.8
AU62  eyes turn right          gaze_yaw -0.8
AU63  eyes up                  gaze_pitch 0.8
AU64  eyes down                gaze_pitch -0.8
====  =======================  ====================================================================

Expressions (after Ekman & Friesen's prototypes; AU intensity):

* happiness: AU6 0.8, AU12 1.0, AU25 0.5
* sadness: AU1 1.0, AU4 0.5, AU15 1.0, AU17 0.4
* surprise: AU1 1.0, AU2 1.0, AU5 1.0, AU26 0.8
* fear: AU1 1.0, AU2 0.6, AU4 0.6, AU5 1.0, AU20 1.0, AU25 0.6, AU26 0.3
* anger: AU4 1.0, AU5 0.6, AU7 0.8, AU23 1.0, AU24 0.5
* disgust: AU9 1.0, AU10 0.7, AU15 0.5, AU16 0.4, AU17 0.5
* neutral: nothing
"""

from __future__ import annotations

from headfit.errors import HeadfitError


def _lr(name, w):
    return {f"{name}_L": w, f"{name}_R": w}


def _merge(*parts):
    out = {}
    for p in parts:
        for k, v in p.items():
            out[k] = out.get(k, 0.0) + v
    return out


ACTION_UNITS = {
    "AU1": _merge(_lr("frontalis_inner", 1.0), _lr("secondary_frontalis", 0.3)),
    "AU2": _merge(_lr("frontalis_outer", 1.0), _lr("frontalis_major", 0.6)),
    "AU4": _merge(_lr("lateral_corrugator", 1.0), _lr("depressor_supercilii", 0.8), {"procerus": 1.0}),
    "AU5": _lr("lid_raise", 1.0),
    "AU6": _merge(_lr("orbicularis_oculi", 1.0), _lr("lid_tighten", 0.2)),
    "AU7": _lr("lid_tighten", 1.0),
    "AU9": _merge(_lr("levator_labii_superioris_alaeque_nasi", 1.0), {"procerus": 0.6}),
    "AU10": _merge(_lr("levator_labii_superioris", 1.0), _lr("zygomatic_minor", 0.3)),
    "AU12": _lr("zygomatic_major", 1.0),
    "AU14": _lr("buccinator", 1.0),
    "AU15": _lr("depressor_anguli_oris", 1.0),
    "AU16": _merge(_lr("depressor_labii_inferioris", 1.0), _lr("minor_angular_depressor", 0.5)),
    "AU17": _lr("mentalis", 1.0),
    "AU18": {"orbicularis_oris": 1.0},
    "AU20": _lr("risorius", 1.0),
    "AU22": _merge({"orbicularis_oris": 0.8}, _lr("depressor_labii_inferioris", 0.5),
                   _lr("levator_labii_superioris", 0.8)),
    "AU23": _merge({"orbicularis_oris": 0.5}, _lr("buccinator", 0.2)),
    "AU24": _lr("mentalis", 0.6),
    "AU25": _merge(_lr("depressor_labii_inferioris", 0.4), {"jaw_open": 0.08}),
    "AU26": {"jaw_open": 0.45},
    "AU27": {"jaw_open": 1.0},
    "AU29": {"jaw_forward": 1.0},
    "AU43": _lr("blink", 1.0),
    "AU45": _lr("blink", 1.0),
    "AU46": {"blink_R": 1.0},
    "AU61": {"gaze_yaw": 0.8},
    "AU62": {"gaze_yaw": -0.8},
    "AU63": {"gaze_pitch": 0.8},
    "AU64": {"gaze_pitch": -0.8},
}

AU_NAMES = {
    "AU1": "inner brow raiser", "AU2": "outer brow raiser", "AU4": "brow lowerer", "AU5": "upper lid raiser",
    "AU6": "cheek raiser", "AU7": "lid tightener", "AU9": "nose wrinkler", "AU10": "upper lip raiser",
    "AU12": "lip corner puller", "AU14": "dimpler", "AU15": "lip corner depressor",
    "AU16": "lower lip depressor", "AU17": "chin raiser", "AU18": "lip pucker", "AU20": "lip stretcher",
    "AU22": "lip funneler", "AU23": "lip tightener", "AU24": "lip pressor", "AU25": "lips part",
    "AU26": "jaw drop", "AU27": "mouth stretch", "AU29": "jaw thrust", "AU43": "eyes closed",
    "AU45": "blink", "AU46": "wink", "AU61": "eyes turn left", "AU62": "eyes turn right", "AU63": "eyes up",
    "AU64": "eyes down",
}

EXPRESSIONS = {
    "neutral": {},
    "happiness": {"AU6": 0.8, "AU12": 1.0, "AU25": 0.5},
    "sadness": {"AU1": 1.0, "AU4": 0.5, "AU15": 1.0, "AU17": 0.4},
    "surprise": {"AU1": 1.0, "AU2": 1.0, "AU5": 1.0, "AU26": 0.8},
    "fear": {"AU1": 1.0, "AU2": 0.6, "AU4": 0.6, "AU5": 1.0, "AU20": 1.0, "AU25": 0.6, "AU26": 0.3},
    "anger": {"AU4": 1.0, "AU5": 0.6, "AU7": 0.8, "AU23": 1.0, "AU24": 0.5},
    "disgust": {"AU9": 1.0, "AU10": 0.7, "AU15": 0.5, "AU16": 0.4, "AU17": 0.5},
}

UNIVERSAL = ("happiness", "sadness", "surprise", "fear", "anger", "disgust")


def _norm_au(key: str):
    """``"AU12"``, ``"au12"``, ``"AU012"`` → ``"AU12"``; None if not an AU name."""
    k = key.strip()
    if len(k) > 2 and k[:2].upper() == "AU" and k[2:].isdigit():
        return f"AU{int(k[2:])}"
    return None


def controls_for(expression_or_weights, controls=None) -> dict:
    """Rig control weights for an expression name or a dict of weights.

    Parameters
    ----------
    expression_or_weights : str or dict
        An expression name (``"happiness"``), or a dict whose keys are expression names (the
        value scales the whole expression), AU names (``"AU12"``: intensity), rig control or
        muscle names, or ``"jaw"`` (= ``jaw_open``). Contributions add up.
    controls : iterable of str, optional
        Known control names (``Rig.controls``); when given, unknown keys raise HeadfitError.

    Returns
    -------
    dict
        control name → value (zeros dropped).
    """
    if isinstance(expression_or_weights, str):
        name = expression_or_weights.strip().lower()
        if name not in EXPRESSIONS:
            raise HeadfitError(f"unknown expression {expression_or_weights!r} (known: {', '.join(EXPRESSIONS)})")
        expression_or_weights = {name: 1.0}
    known = None if controls is None else set(controls)
    out: dict = {}

    def add(k, v):
        out[k] = out.get(k, 0.0) + v

    for key, w in dict(expression_or_weights).items():
        try:
            w = float(w)
        except (TypeError, ValueError):
            raise HeadfitError(f"weight of {key!r} is not a number: {w!r}") from None
        au = _norm_au(key)
        if key.lower() in EXPRESSIONS:
            for a, i in EXPRESSIONS[key.lower()].items():
                for c, v in ACTION_UNITS[a].items():
                    add(c, w * i * v)
        elif au is not None:
            if au not in ACTION_UNITS:
                raise HeadfitError(f"action unit {key!r} is not in the FACS table (known: "
                                   f"{', '.join(ACTION_UNITS)})")
            for c, v in ACTION_UNITS[au].items():
                add(c, w * v)
        else:
            c = "jaw_open" if key == "jaw" else key
            if known is not None and c not in known:
                raise HeadfitError(f"unknown control {key!r}")
            add(c, w)
    return {k: v for k, v in out.items() if v != 0.0}
