"""The material phases of Algorithm 1: granular flow, dust cloud, transitions, moisture, air."""
