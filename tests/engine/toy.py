"""A tiny registered model, dataset and metric, so tools/train.py and tools/test.py can be run end
to end before (and independently of) the detector."""
import torch
from mmdet3d.registry import DATASETS, METRICS, MODELS
from mmengine.evaluator import BaseMetric
from mmengine.model import BaseModel
from torch.utils.data import Dataset


@DATASETS.register_module()
class ToyRegressionDataset(Dataset):
    def __init__(self, n=64):
        g = torch.Generator().manual_seed(1)
        self.x = torch.randn(n, 4, generator=g)
        self.y = self.x @ torch.tensor([1., -2., 3., .5])

    def __len__(self):
        return len(self.x)

    def __getitem__(self, i):
        return dict(inputs=self.x[i], target=self.y[i])


@MODELS.register_module()
class ToyRegressor(BaseModel):
    def __init__(self):
        super().__init__()
        self.lin = torch.nn.Linear(4, 1)

    def forward(self, inputs, target=None, mode='tensor'):
        pred = self.lin(inputs).squeeze(-1)
        if mode == 'loss':
            return dict(loss=((pred - target) ** 2).mean())
        if mode == 'predict':
            return [dict(pred=p, target=t) for p, t in zip(pred, target)]
        return pred


@METRICS.register_module()
class ToyMSE(BaseMetric):
    def process(self, data_batch, data_samples):
        self.results += [float((d['pred'] - d['target']) ** 2) for d in data_samples]

    def compute_metrics(self, results):
        return dict(mse=sum(results) / len(results))
