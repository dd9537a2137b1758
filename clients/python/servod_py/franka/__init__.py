"""servod-franka: the bridge from servod's commands to a Franka arm through pylibfranka (its
own limits checked by gate, followed by a jerk-limited follower), the relay between the
bus and the bridge, and franka-sim's FR3 model."""
