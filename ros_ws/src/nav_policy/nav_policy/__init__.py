"""Gymnasium environment, observation and reward, SAC training and evaluation of the navigation controller."""
