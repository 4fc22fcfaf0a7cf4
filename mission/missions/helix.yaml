# The paper's run No.3: the helix (34) in still air (duration not given: 100 s).
name: helix
description: "paper No.3: helix x = sin(pi t/10), y = -1 + cos(pi t/10), z = t + sin(pi t/10), no wind"
airframe: paper
duration_s: 100.0
trajectory: {kind: helix}
