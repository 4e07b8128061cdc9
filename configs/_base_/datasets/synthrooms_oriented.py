# SynthRooms-oriented: ARKitScenes' 17 classes, boxes with yaw.
_base_ = ['./synthrooms.py']
data_root = 'data/synthrooms_oriented/'
taxonomy = 'arkitscenes'
train_dataloader = dict(dataset=dict(data_root=data_root, taxonomy=taxonomy))
val_dataloader = dict(dataset=dict(data_root=data_root, taxonomy=taxonomy))
test_dataloader = val_dataloader
