"""The phone's one maximum sensor range, and the two beyond-paper ranges the default method uses instead.

The paper has a single "maximum sensor range" l: the length of an empty view ray in the recency update, and the
distance the target rule keeps a target from the nearest robot. Vision, mapping and the target rule all read
`MAX_SENSOR_RANGE_MM` here; the default method overrides two of them by name (`phone_app.method`: "long-vision",
"near-mapping"), so a reader sees each deviation as a switch rather than as three unrelated constants.

Why 1.5 m: the camera's floor is 0.36 m (bottom row) to the horizon; at 1.5 m one image row is about 3 cm of range
and a 0.7 deg pitch sway a 6 % range error, about the limit at which a contact still lands in the right 25 cm cell
(docs/perception.md, "Why 4/4 and 1.5 m"). The paper gives the rule, not the amount: this is chosen once.
"""

MAX_SENSOR_RANGE_MM = 1500
LONG_VISION_RANGE_MM = 2000  # "long-vision": contacts and empty rays reported out to 2 m
NEAR_MAPPING_RANGE_MM = 1200  # "near-mapping": only contacts within 1.2 m go on the map
