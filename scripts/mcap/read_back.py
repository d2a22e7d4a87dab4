"""Read an MCAP file findernet wrote with the Python `mcap` reader: a bag of
`findernet-sim generate --format mcap` through `mcap-ros2-support`'s decoder (every ros2msg
schema must parse and every message decode), or the broker's `map.mcap` (every JSON schema
and message must parse as JSON). Prints per topic its schema, count, and a few values.

    read_back.py FILE.mcap
"""
import json
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def main():
    topics = {}
    with open(sys.argv[1], "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        if summary and all(c.message_encoding == "json" for c in summary.channels.values()):
            for schema, channel, message in reader.iter_messages():
                json.loads(schema.data)
                decoded = json.loads(message.data)
                t = topics.setdefault(channel.topic, {"schema": schema.name, "encoding": schema.encoding, "messages": 0})
                t["messages"] += 1
                t["keys"] = sorted(decoded)
            print(json.dumps(topics, indent=1))
            return
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            t = topics.setdefault(channel.topic, {"schema": schema.name, "encoding": schema.encoding, "messages": 0})
            t["messages"] += 1
            if schema.name == "sensor_msgs/msg/PointCloud2" and "fields" not in t:
                t["fields"] = [(fld.name, fld.offset, fld.datatype) for fld in decoded.fields]
                t["first_points"] = decoded.width * decoded.height
                t["first_stamp"] = decoded.header.stamp.sec + decoded.header.stamp.nanosec * 1e-9
            if schema.name == "geometry_msgs/msg/PoseStamped" and "first_position" not in t:
                p = decoded.pose.position
                t["first_position"] = [p.x, p.y, p.z]
    print(json.dumps(topics, indent=1))


if __name__ == "__main__":
    main()
