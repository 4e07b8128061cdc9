# SynthRooms-oriented (ARKitScenes' 17 classes, yaw boxes) with the tiny model.
_base_ = ['./mvsdet_tiny_synthrooms.py']
data_root = 'data/synthrooms_oriented/'
taxonomy = 'arkitscenes'
model = dict(bbox_head=dict(num_classes=17, with_yaw=True))
train_dataloader = dict(dataset=dict(data_root=data_root, taxonomy=taxonomy))
val_dataloader = dict(dataset=dict(data_root=data_root, taxonomy=taxonomy))
test_dataloader = val_dataloader
