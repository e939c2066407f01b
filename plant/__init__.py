"""The robot and its sensor side: kinematics, disturbances, references, error, triggers."""
