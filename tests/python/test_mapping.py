"""Every field of the replies the package maps into dataclasses is there:
the dataclass of each message (result.py) has exactly the message's fields,
compared with the descriptors of brdfd_pb2, which is generated from
proto/brdfd.proto at build time. A field added to the .proto without its
dataclass field fails here (the mapping used to drop such fields without a
word: Health.peers_refused was missing)."""

from dataclasses import fields

import pytest

from brdfd import brdfd_pb2 as pb
from brdfd import result

# (dataclass, message it is made from by result.from_msg or by hand)
MAPPED = [
    (result.Limits, pb.Limits),
    (result.ServerInfo, pb.HelloReply),
    (result.Health, pb.HealthReply),
    (result.Stats, pb.StatsReply),
    (result.Upload, pb.UploadSceneReply),
    (result.Progress, pb.Progress),
    (result.RenderReport, pb.RenderReport),
    (result.CompareResult, pb.CompareReply),
]


@pytest.mark.parametrize("cls,msg", MAPPED, ids=lambda x: getattr(x, "__name__", str(x)))
def test_dataclass_has_every_field_of_its_message(cls, msg):
    have = [f.name for f in fields(cls)]
    want = [f.name for f in msg.DESCRIPTOR.fields]
    missing = [n for n in want if n not in have]
    extra = [n for n in have if n not in want]
    assert not missing, "%s lacks %s of %s" % (cls.__name__, missing, msg.DESCRIPTOR.full_name)
    assert not extra, "%s has %s, not in %s" % (cls.__name__, extra, msg.DESCRIPTOR.full_name)


def test_from_msg_copies_every_value():
    """Each field of a RenderReport, Limits and HealthReply with a distinct
    value lands in the dataclass field of its name."""
    for cls, msg_cls in [(result.RenderReport, pb.RenderReport), (result.Limits, pb.Limits),
                         (result.Health, pb.HealthReply), (result.Stats, pb.StatsReply)]:
        msg = msg_cls()
        expect = {}
        for i, fd in enumerate(msg_cls.DESCRIPTOR.fields, start=1):
            if fd.type == fd.TYPE_STRING:
                v = "s%d" % i
            elif fd.type in (fd.TYPE_DOUBLE, fd.TYPE_FLOAT):
                v = i + 0.5
            elif fd.type == fd.TYPE_BOOL:
                v = True
            else:
                v = 1000 + i
            setattr(msg, fd.name, v)
            expect[fd.name] = v
        got = result.from_msg(cls, msg)
        assert {k: getattr(got, k) for k in expect} == expect


def test_the_test_sees_a_missing_field():
    """The comparison above fails for a dataclass without a field (one
    without RenderReport.layers_truncated, as the package once was)."""
    from dataclasses import make_dataclass
    short = make_dataclass("RenderReport", [(f.name, int) for f in fields(result.RenderReport)
                                            if f.name != "layers_truncated"])
    with pytest.raises(AssertionError, match="lacks.*layers_truncated"):
        test_dataclass_has_every_field_of_its_message(short, pb.RenderReport)
