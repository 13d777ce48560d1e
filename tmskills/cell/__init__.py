"""The wiping cell as a model: the Panda, the sprung tool, the surfaces, and their composition.

``robot`` and ``tool`` are parts lists from published numbers, ``surfaces`` holds the
surfaces as data (a height function and a pose), ``scene`` composes them into one compiled
``MjModel``; ``geometry`` and ``ik`` are the rotation and inverse-kinematics helpers the
cell's users share. Nothing here runs a controller.
"""
