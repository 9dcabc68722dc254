# Joint map: the LaFAN1 BVH skeleton (Ubisoft La Forge; the dataset GMR and the paper retarget from).
name: lafan1
description: Ubisoft LaFAN1 BVH skeleton (Hips, Spine, Spine1, Spine2, Neck, Head, Left/Right UpLeg, Leg, Foot, Toe, Shoulder, Arm, ForeArm, Hand); files are centimetres, y up
legs:                       # hip -> knee -> ankle: the G1 / human leg-length ratio scales the clip
  left: [LeftUpLeg, LeftLeg, LeftFoot]
  right: [RightUpLeg, RightLeg, RightFoot]
feet:                       # stance detection: the lowest of these joints per side
  left: [LeftFoot, LeftToe]
  right: [RightFoot, RightToe]
bodies:
  pelvis:
    joint: Hips
    position: 0.2             # the G1 pelvis origin sits ~10 cm above its hip joints, a human's Hips about level
    orientation: 1.0
    frame: {left: LeftUpLeg, right: RightUpLeg, up_from: mid, up_to: Spine}
  torso_link:                 # the G1 torso origin is at the waist, where a human's first spine joint is
    joint: Spine
    position: 0.2
    orientation: 1.0
    frame: {left: LeftShoulder, right: RightShoulder, up_from: Spine, up_to: mid}
  left_hip_pitch_link: {joint: LeftUpLeg, position: 0.5}
  right_hip_pitch_link: {joint: RightUpLeg, position: 0.5}
  left_knee_link: {joint: LeftLeg, position: 1.0}
  right_knee_link: {joint: RightLeg, position: 1.0}
  left_ankle_roll_link:
    joint: LeftFoot
    position: 1.5
    orientation: 0.3
    frame: {forward: [LeftFoot, LeftToe], rotation: true}   # BVH: the foot's own rotation
  right_ankle_roll_link:
    joint: RightFoot
    position: 1.5
    orientation: 0.3
    frame: {forward: [RightFoot, RightToe], rotation: true}   # BVH: the foot's own rotation
  left_shoulder_pitch_link: {joint: LeftShoulder}   # correspondence only (the torso frame)
  right_shoulder_pitch_link: {joint: RightShoulder}
  left_shoulder_roll_link: {joint: LeftArm, position: 0.3}
  right_shoulder_roll_link: {joint: RightArm, position: 0.3}
  left_elbow_link: {joint: LeftForeArm, position: 1.0, orientation: 0.5, frame: rotation}
  right_elbow_link: {joint: RightForeArm, position: 1.0, orientation: 0.5, frame: rotation}
  left_wrist_yaw_link: {joint: LeftHand, position: 1.0, orientation: 0.5, frame: rotation}
  right_wrist_yaw_link: {joint: RightHand, position: 1.0, orientation: 0.5, frame: rotation}
  left_palm: {joint: LeftHand_end, position: 0.5, optional: true}    # a hand End Site, where the file has one
  right_palm: {joint: RightHand_end, position: 0.5, optional: true}
