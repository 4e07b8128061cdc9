# ARKitScenes 3DOD posed images, converted by tools/create_data.py arkitscenes.
_base_ = ['./scannet_multiview.py']
data_root = 'data/arkitscenes/'
taxonomy = 'arkitscenes'
train_dataloader = dict(dataset=dict(data_root=data_root, taxonomy=taxonomy,
                                     ann_file='arkitscenes_infos_train.pkl'))
val_dataloader = dict(dataset=dict(data_root=data_root, taxonomy=taxonomy,
                                   ann_file='arkitscenes_infos_val.pkl'))
test_dataloader = val_dataloader
