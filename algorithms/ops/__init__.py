"""The maths, pure torch (no Ray, no RLlib): V-trace targets, PPO loss terms, PopArt."""
