"""MVSNeck: per-view plane-sweep cost volume -> depth probability volume and depth proposals."""
from typing import Dict, Optional

import torch
import torch.nn.functional as F
from mmdet3d.registry import MODELS
from mmengine.model import BaseModule
from torch import nn
from torch.utils.checkpoint import checkpoint

from .. import geometry
from .precision import conv_autocast, to_float

PRIOR_SOURCES = ('features', 'image')
COST_SAMPLES = ('seen', 'all')


def _gn(c):
    # per-sample normalisation: chunking the views over the cost volume changes nothing
    return nn.GroupNorm(min(4, c), c)


def _conv3d(cin, cout, stride=1):
    return nn.Sequential(nn.Conv3d(cin, cout, 3, stride, 1, bias=False), _gn(cout),
                         nn.ReLU(inplace=True))


class CostRegularizer(nn.Module):
    """Shallow 2-level 3D U-Net over (planes, h, w). (V, C, M, h, w) -> (V, 2, M, h, w):
    per-plane logit and raw offset.

    The decoder upsamples trilinearly to the skip's shape and then convolves: a stride-2, kernel-2
    transposed convolution gives every output voxel one of 8 kernel taps by its parity, which
    printed a checkerboard on the predicted depth. ``zero_init_logits`` starts the logit output at
    exactly 0, so that at initialisation the distribution is the matching prior alone.
    """

    # oneDNN's CPU 3D convolutions with few channels run ~2x faster channels-last (forward and
    # backward, 2 cores); the values do not change beyond float rounding
    memory_format = torch.channels_last_3d

    def __init__(self, in_channels, channels=(8, 16), zero_init_logits=False):
        super().__init__()
        c0, c1 = channels
        self.enc0 = _conv3d(in_channels, c0)
        self.enc1 = nn.Sequential(_conv3d(c0, c1, 2), _conv3d(c1, c1))
        self.up = _conv3d(c1, c0)
        self.head = nn.Conv3d(c0, 2, 3, 1, 1)
        if zero_init_logits:
            with torch.no_grad():
                self.head.weight[0].zero_()
                self.head.bias[0].zero_()

    def forward(self, x):
        """x (V, C, M, h, w) -> (V, 2, M, h, w)."""
        x = x.contiguous(memory_format=self.memory_format)
        s = self.enc0(x)
        y = F.interpolate(self.enc1(s), size=s.shape[-3:], mode='trilinear', align_corners=False)
        return self.head(s + self.up(y))


@MODELS.register_module()
class MVSNeck(BaseModule):
    """Plane sweep against each view's nearest views, variance cost, 3D CNN, depth proposals.

    For every reference view: its ``num_neighbors`` nearest views by camera-centre distance are
    warped onto ``num_planes`` fronto-parallel planes uniform on ``depth_range`` with the planar
    homographies (``geometry.plane_sweep_grid``). The cost is the variance of the reference and
    the warped sources at each (plane, pixel), accumulated as running sums (no stack of warped
    volumes); ``cost_samples`` says which samples count (see :meth:`variance_cost`). A shallow
    3D U-Net turns it into per-plane logits and offsets. With ``matching_prior`` the logits are
    ``cnn(cost) - alpha * c`` where c is the channel-mean cost normalised by its mean over the
    view, and alpha > 0 is learned (starts at ``prior_weight``); the CNN's logit output starts at
    zero, so at initialisation the distribution already prefers the planes that match.
    ``prob`` = softmax over planes; ``plane_depth`` = d_m + offset_m with
    offset_m = (sigmoid - 0.5) * plane spacing (so each plane moves within its own bin); the
    expected depth is sum_m prob_m * plane_depth_m; proposals are the ``topk`` most probable planes.

    N = 1 (no neighbour): no plane is seen, the cost is 0 everywhere and the distribution is
    whatever the regulariser makes of an uninformative volume (uniform at init with the prior);
    detection then leans on the soft weights rather than on matching.

    Args:
        in_channels: channels of the stride-4 input features.
        match_channels: features are reduced to this many channels before matching.
        cost_samples: 'seen' (default): only source samples that land inside the source image
            count, the variance is the unbiased one over them, a (plane, pixel) no source sees
            gets the pixel's worst cost, and the fraction of sources that see each (plane,
            pixel) is one more input channel of the regulariser. 'all': MVSNet's variance, as
            the official MVSDet code computes it: every source counts, a sample outside a source
            image reads zero features, the biased variance over the S + 1 samples, the cost
            alone into the regulariser. The paper does not say which; docs/method.md has the
            measurements behind the default.
        matching_prior: subtract the learned multiple of the normalised cost from the logits (a
            deviation from the paper, whose CNN starts from a random sign: docs/method.md).
        prior_weight: alpha at initialisation (> 0).
        prior_source: what the matching prior matches. 'features': the matching features
            (``reduce`` of FPN level 0) that the cost volume is built from. 'image': the RGB
            image area-pooled to the feature map's size and the backbone's first stride-4 stage,
            each channel standardised over the scene; no gradient flows back through them here,
            but the first stage is still trained by the detection loss through the FPN, so the
            prior changes as the backbone does. Their normalised cost is also one more input
            channel of the regulariser. Why 'image' in the tiny configs: docs/method.md.
        view_chunk: reference views per cost-volume chunk (memory knob, results do not depend on it).
        with_cp: activation checkpointing of the regulariser (training memory).

    Attribute ``autocast`` (None, or a torch dtype; :class:`MVSDet` sets it from its own
    ``autocast``): the dtype the reduction and the regulariser's convolutions run at; the cost,
    the prior, the softmax and the depths are float32 whatever it is.
    """

    autocast = None

    def __init__(self, in_channels: int = 256, match_channels: int = 32, num_planes: int = 12,
                 depth_range=(0.2, 5.0), num_neighbors: int = 2, topk: int = 3,
                 reg_channels=(8, 16), cost_samples: str = 'seen', matching_prior: bool = True,
                 prior_weight: float = 3.0, prior_source: str = 'features', view_chunk: int = 8,
                 with_cp: bool = False, init_cfg=None):
        super().__init__(init_cfg)
        if num_planes < 2 or not 0 < depth_range[0] < depth_range[1]:
            raise ValueError(f'MVSNeck: need num_planes >= 2 and 0 < d_min < d_max, got '
                             f'num_planes={num_planes}, depth_range={depth_range}')
        if cost_samples not in COST_SAMPLES:
            raise ValueError(f'MVSNeck: cost_samples must be one of {COST_SAMPLES}, got '
                             f'{cost_samples!r}')
        if prior_source not in PRIOR_SOURCES:
            raise ValueError(f'MVSNeck: prior_source must be one of {PRIOR_SOURCES}, got '
                             f'{prior_source!r}')
        if prior_source != 'features' and not matching_prior:
            raise ValueError(f'MVSNeck: prior_source={prior_source!r} needs matching_prior=True')
        if matching_prior and not prior_weight > 0:
            raise ValueError(f'MVSNeck: prior_weight must be > 0, got {prior_weight}')
        for name, v in (('num_neighbors', num_neighbors), ('topk', topk),
                        ('view_chunk', view_chunk), ('match_channels', match_channels)):
            if not isinstance(v, int) or v < 1:
                raise ValueError(f'MVSNeck: {name} must be a positive integer, got {v!r}')
        self.num_planes, self.depth_range = num_planes, tuple(depth_range)
        self.num_neighbors, self.topk = num_neighbors, min(topk, num_planes)
        self.view_chunk, self.with_cp = view_chunk, with_cp
        self.reduce = nn.Sequential(nn.Conv2d(in_channels, match_channels, 3, 1, 1, bias=False),
                                    nn.BatchNorm2d(match_channels), nn.ReLU(inplace=True),
                                    nn.Conv2d(match_channels, match_channels, 1))
        # input channels beside the cost: the visibility of each (plane, pixel) in the sources
        # ('seen') and the image prior's normalised cost
        self.prior_source, self.cost_samples = prior_source, cost_samples
        extra = (cost_samples == 'seen') + (prior_source == 'image')
        self.regularizer = CostRegularizer(match_channels + extra, reg_channels,
                                           zero_init_logits=matching_prior)
        self.matching_prior = matching_prior
        if matching_prior:  # alpha = exp(log_alpha) stays positive
            self.log_prior_weight = nn.Parameter(torch.tensor(float(prior_weight)).log())
        self.register_buffer('planes', torch.linspace(*self.depth_range, num_planes),
                             persistent=False)

    @property
    def spacing(self) -> float:
        return (self.depth_range[1] - self.depth_range[0]) / (self.num_planes - 1)

    def variance_cost(self, f: torch.Tensor, K: torch.Tensor, cam2world: torch.Tensor,
                      ref: torch.Tensor, neighbors: torch.Tensor):
        """Variance cost of reference views ``ref`` (V,) against their ``neighbors`` (V, S).

        ``cost_samples='seen'``: only source samples that land inside the source image (and in
        front of it) count, so a plane whose warp leaves a source image is not penalised by zero
        padding there. The variance is the unbiased one over the n samples that exist (sum of
        squared deviations / (n - 1)), so a plane one source sees is not favoured over one both
        see (the biased variance of 2 samples is 25 % below that of 3 at the same noise). A
        (plane, pixel) that no source sees has only the reference sample, no evidence at all: it
        gets that pixel's worst cost (per channel, over the planes some source sees), so it
        never reads as a match; a pixel no source sees at any plane keeps 0 everywhere
        (uninformative: all planes equal).

        ``cost_samples='all'``: MVSNet's variance. Every source sample counts; one outside the
        source image (or behind it) reads zero features; the variance is the biased one over the
        S + 1 samples.

        f (N, C, h, w) matching features, K (N, 3, 3) at feature resolution, cam2world (N, 4, 4)
        -> cost (V, C, M, h, w) and visibility (V, 1, M, h, w): the fraction of the S sources
        that see each (plane, pixel).
        """
        V, S = neighbors.shape
        C, h, w = f.shape[1:]
        M = self.num_planes
        every = self.cost_samples == 'all'
        # without autograd (test) the sums accumulate in place: two (V, C, M, h, w) buffers
        # instead of a fresh tensor per operation
        inplace = not torch.is_grad_enabled()
        # the sums run over deviations from the reference sample (the variance is
        # shift-invariant; the reference's own deviation is 0): sum x^2 - (sum x)^2 / n on raw
        # features cancels catastrophically where their mean dwarfs their spread (ReLU features
        # of an untrained net: mean 0.26, spread 1e-3, relative error ~1e-2 in float32)
        x = f[ref].unsqueeze(2)  # (V, C, 1, h, w)
        # the first source's deviations start the sums (no zero-filled buffers to add them to)
        total = total_sq = None
        seen = torch.zeros(V, 1, M, h, w, dtype=f.dtype, device=f.device)
        if S:
            ref2src = geometry.invert_rigid(cam2world[neighbors]) @ cam2world[ref][:, None]
            grid, front = geometry.plane_sweep_grid(K[ref], K[neighbors], ref2src,
                                                    self.planes.to(f.dtype), h, w)
            inside = front & (grid.abs() <= 1).all(-1)  # (V, S, M, h, w)
            for s in range(S):
                warped = F.grid_sample(f[neighbors[:, s]], grid[:, s].reshape(V, M * h, w, 2),
                                       mode='bilinear', padding_mode='zeros',
                                       align_corners=True).view(V, C, M, h, w)
                m = inside[:, s].unsqueeze(1).to(f.dtype)
                # 'all': a point behind the source reads zero features too, as outside it
                # (zero padding gives the rest); 'seen': unseen samples contribute nothing
                keep = front[:, s].unsqueeze(1).to(f.dtype) if every else m
                if inplace:  # keep is 0 / 1
                    if every:
                        warped.mul_(keep).sub_(x)
                    else:  # (dev keep)^2 = dev^2 keep
                        warped.sub_(x).mul_(keep)
                    if total is None:
                        total, total_sq = warped, warped * warped
                    else:
                        total.add_(warped)
                        total_sq.addcmul_(warped, warped)
                    seen.add_(m)
                else:
                    dev = warped * keep - x if every else (warped - x) * keep
                    total = dev if total is None else total + dev
                    total_sq = dev * dev if total_sq is None else total_sq + dev * dev
                    seen = seen + m
                del warped
        if total is None:
            total, total_sq = f.new_zeros(V, C, M, h, w), f.new_zeros(V, C, M, h, w)
        visibility = seen / max(S, 1)
        if every:  # n = S + 1 samples everywhere, divided by n
            n = float(S + 1)
            if inplace:
                return total_sq.sub_(total.mul_(total).div_(n)).clamp_(min=0).div_(n), visibility
            return (total_sq - total * total / n).clamp(min=0) / n, visibility
        count = seen + 1  # the reference and the sources that see the (plane, pixel)
        unseen = (count < 1.5).to(f.dtype)  # only the reference sample
        dof = (count - 1).clamp(min=1)
        if inplace:
            var = total_sq.sub_(total.mul_(total).div_(count)).clamp_(min=0).div_(dof)
            # unseen entries are exactly 0 here (no deviation was added), so the max over planes
            # is the max over the seen ones (0 when none is seen)
            var.addcmul_(unseen, var.amax(2, keepdim=True))
        else:
            var = (total_sq - total * total / count).clamp(min=0) / dof
            var = var + unseen * var.amax(2, keepdim=True)
        return var, visibility

    def prior(self, cost: torch.Tensor, f_ref: torch.Tensor) -> torch.Tensor:
        """The matching prior's logits. cost (V, C, M, h, w), f_ref (V, C, h, w) the reference
        views' matching features -> (V, M, h, w) = -alpha * c, c the channel-mean cost over its
        mean over the view's planes and pixels: scale-free (learned features change their
        magnitude), and a textureless pixel, whose costs all sit near 0, stays near uniform
        instead of having its noise blown up. The view mean is floored at ``0.05`` x the
        reference's own feature variance over its pixels: a view whose neighbours show the same
        image (a repeated frame, a still camera) has a cost of pure rounding noise (~1e-8), which
        the plain ratio would turn into O(1) logits with gradients ~1e8 times too large."""
        return -self.log_prior_weight.exp() * self.normalized_cost(cost, f_ref)

    @staticmethod
    def normalized_cost(cost: torch.Tensor, f_ref: torch.Tensor) -> torch.Tensor:
        """cost (V, C, M, h, w), f_ref (V, C, h, w) -> (V, M, h, w): the channel-mean cost over
        its mean over each view's planes and pixels (floored, see :meth:`prior`)."""
        c = cost.mean(1)
        floor = 0.05 * f_ref.var((2, 3)).mean(1).view(-1, 1, 1, 1)
        return c / torch.maximum(c.mean((1, 2, 3), keepdim=True), floor).clamp(min=1e-12)

    @staticmethod
    def image_prior_features(imgs: torch.Tensor, stage: torch.Tensor) -> torch.Tensor:
        """The parameter-free features of ``prior_source='image'``: imgs (N, 3, H, W) (any
        affine colour normalisation), stage (N, C0, h, w) the backbone's first stride-4 stage ->
        (N, 3 + C0, h, w), detached, every channel standardised over the scene's views and
        pixels (so the RGB and the C0 backbone channels weigh by their count, and neither's
        scale matters)."""
        rgb = F.interpolate(imgs.detach(), size=stage.shape[-2:], mode='area')
        x = torch.cat([rgb, stage.detach()], 1)
        mu = x.mean((0, 2, 3), keepdim=True)
        sd = x.std((0, 2, 3), keepdim=True).clamp(min=1e-6)
        return (x - mu) / sd

    def gt_depth_loss(self, out: Dict[str, torch.Tensor], gt: torch.Tensor) -> torch.Tensor:
        """Supervision by GT depth, for diagnostics only (MVSDet itself never sees GT depth):
        cross-entropy of the plane nearest the GT + L1 of the expected depth, over the pixels
        whose GT lies within half a plane spacing of the planes' range.

        out: :meth:`forward`'s dict for N views; gt (N, h, w) metres (0 = unknown) -> scalar.
        """
        half = self.spacing / 2
        ok = (gt >= self.depth_range[0] - half) & (gt <= self.depth_range[1] + half)
        target = (gt[:, None] - self.planes.view(1, -1, 1, 1).to(gt.dtype)).abs().argmin(1)
        nll = -out['prob'].clamp(min=1e-8).log().gather(1, target[:, None])[:, 0]
        l1 = (out['depth'] - gt).abs()
        return ((nll + l1) * ok).sum() / ok.sum().clamp(min=1)

    def forward(self, feats: torch.Tensor, K: torch.Tensor, cam2world: torch.Tensor,
                prior_feats: Optional[torch.Tensor] = None) -> Dict[str, torch.Tensor]:
        """One scene.

        Args:
            feats (N, C, h, w) stride-4 features; K (N, 3, 3) intrinsics at the feature map's
            resolution; cam2world (N, 4, 4); prior_feats (N, Cp, h, w): with
            ``prior_source='image'`` the features the prior matches
            (:meth:`image_prior_features`), else unused.
        Returns:
            dict: prob (N, M, h, w) softmax over planes; plane_depth (N, M, h, w) with offsets;
            depth (N, h, w) expected depth; topk_depth, topk_score (N, k, h, w) (raw
            probabilities, highest first).
        """
        N, _, h, w = feats.shape
        geometry.check_cameras(N, K, cam2world, 'MVSNeck', 'feature maps')
        use_image = self.prior_source == 'image'
        if use_image and (prior_feats is None or prior_feats.shape[0] != N
                          or prior_feats.shape[-2:] != (h, w)):
            raise ValueError("MVSNeck: prior_source='image' needs prior_feats (N, C, h, w) of "
                             f'the feature maps\' N={N}, h={h}, w={w}, got '
                             f'{None if prior_feats is None else tuple(prior_feats.shape)}')
        with conv_autocast(self.autocast, feats.device):
            if self.training:  # BatchNorm statistics over all views, as in an unchunked pass
                f = to_float(self.reduce(feats))
            else:  # running statistics: chunking is exact, and avoids a copy of all N input maps
                f = torch.cat([to_float(self.reduce(feats[v0:v0 + self.view_chunk]))
                               for v0 in range(0, N, self.view_chunk)])
        nb = geometry.nearest_views(cam2world, self.num_neighbors).to(feats.device)
        logits, offsets = [], []
        for r0 in range(0, N, self.view_chunk):
            ref = torch.arange(r0, min(N, r0 + self.view_chunk), device=feats.device)
            cost, vis = self.variance_cost(f, K, cam2world, ref, nb[ref])
            if use_image:
                # fixed features: no gradient to carry, so the sums may accumulate in place
                with torch.no_grad():
                    pcost, _ = self.variance_cost(prior_feats, K, cam2world, ref, nb[ref])
                    c = self.normalized_cost(pcost, prior_feats[ref])
                del pcost
            elif self.matching_prior:
                c = self.normalized_cost(cost, f[ref])
            # the regulariser's input written once, in its memory layout (a cat and then a
            # layout change would copy the (V, C, M, h, w) cost twice)
            parts = [cost] + ([vis] if self.cost_samples == 'seen' else []) \
                + ([c[:, None]] if use_image else [])
            x = torch.empty((cost.shape[0], sum(t.shape[1] for t in parts)) + cost.shape[2:],
                            dtype=cost.dtype, device=cost.device,
                            memory_format=self.regularizer.memory_format)
            c0 = 0
            for t in parts:
                x[:, c0:c0 + t.shape[1]] = t
                c0 += t.shape[1]
            del parts, cost, vis
            with conv_autocast(self.autocast, x.device):
                if self.with_cp and self.training:
                    reg = checkpoint(self.regularizer, x, use_reentrant=False)
                else:
                    reg = self.regularizer(x)
            reg = to_float(reg)
            del x
            logit = reg[:, 0]
            if self.matching_prior:  # = self.prior(), on whichever features it matches
                logit = logit - self.log_prior_weight.exp() * c
            logits.append(logit)
            offsets.append(reg[:, 1])
        prob = torch.cat(logits).softmax(1)  # (N, M, h, w)
        offset = (torch.sigmoid(torch.cat(offsets)) - 0.5) * self.spacing
        plane_depth = self.planes.view(1, -1, 1, 1).to(offset.dtype) + offset
        depth = (prob * plane_depth).sum(1)
        score, idx = prob.topk(self.topk, dim=1)
        return dict(prob=prob, plane_depth=plane_depth, depth=depth,
                    topk_depth=plane_depth.gather(1, idx), topk_score=score)
