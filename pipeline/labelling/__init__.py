"""A person labels preference queries in the browser: clips, the answer log, the server, the online labeler."""
from pipeline.labelling.answers import LABELS, Answer, AnswerLog, apply_answers, new_answer, read_answers, show_sides
from pipeline.labelling.clips import RenderSettings, ReplayRenderer, encode_strip
from pipeline.labelling.server import LabelServer, Session
from pipeline.labelling.session import HumanLabeler

__all__ = ["LABELS", "Answer", "AnswerLog", "apply_answers", "new_answer", "read_answers", "show_sides", "RenderSettings",
           "ReplayRenderer", "encode_strip", "LabelServer", "Session", "HumanLabeler"]
