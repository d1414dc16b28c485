"""A small VQ-VAE of our own: the embedded default image tokenizer, trainable on CPU in minutes.

Conv encoder (``n_down`` stride-2 convs, factor ``2 ** n_down``; 3 -> 64x64 to 8x8 or 128x128 to
16x16) -> 1x1 projection -> nearest codebook vector (EMA codebook updates, dead-code restarts,
straight-through gradients, commitment loss) -> mirrored transposed-conv decoder. Saved as
``model.safetensors`` + ``config.json``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import load_file, save_file
from torch import nn

from sa_moe.plugins.vision.base import ImageTokenizerError, as_uint8_images, check_ids, grid_shape

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
FORMAT = "sa_moe.vqvae/1"


@dataclass
class VQVAEConfig:
    """Sizes of the VQ-VAE. spatial factor = 2 ** n_down."""

    codebook_size: int = 256
    code_dim: int = 32
    channels: int = 32
    n_down: int = 3
    n_res: int = 1
    ema_decay: float = 0.95
    commitment: float = 0.25

    @property
    def spatial_factor(self) -> int:
        """Pixels per id along each side."""
        return 2**self.n_down


class _Res(nn.Module):
    def __init__(self, c: int) -> None:
        super().__init__()
        self.block = nn.Sequential(
            nn.ReLU(), nn.Conv2d(c, c, 3, padding=1), nn.ReLU(), nn.Conv2d(c, c, 1)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.block(x)


class EMAQuantizer(nn.Module):
    """Nearest-neighbour codebook [K, d] updated by exponential moving averages (no gradient)."""

    def __init__(self, codebook_size: int, dim: int, decay: float) -> None:
        super().__init__()
        self.decay = decay
        embed = torch.randn(codebook_size, dim) * 0.1
        self.register_buffer("embed", embed)
        self.register_buffer("cluster_size", torch.ones(codebook_size))
        self.register_buffer("embed_sum", embed.clone())

    def codes(self, z: torch.Tensor) -> torch.Tensor:
        """Vectors z [N, d] -> nearest code ids [N]."""
        dist = (
            z.pow(2).sum(1, keepdim=True) - 2 * z @ self.embed.t() + self.embed.pow(2).sum(1)[None]
        )
        return dist.argmin(1)

    def forward(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Vectors z [N, d] -> (quantised [N, d] with straight-through gradient, ids [N])."""
        ids = self.codes(z.detach())
        q = self.embed[ids]
        if self.training:
            self._update(z.detach(), ids)
        return z + (q - z).detach(), ids

    @torch.no_grad()
    def _update(self, z: torch.Tensor, ids: torch.Tensor) -> None:
        onehot = F.one_hot(ids, self.embed.shape[0]).type(z.dtype)
        self.cluster_size.mul_(self.decay).add_(onehot.sum(0), alpha=1 - self.decay)
        self.embed_sum.mul_(self.decay).add_(onehot.t() @ z, alpha=1 - self.decay)
        n = self.cluster_size.sum()
        size = (self.cluster_size + 1e-5) / (n + self.embed.shape[0] * 1e-5) * n
        self.embed.copy_(self.embed_sum / size[:, None])
        # restart codes nobody uses at random encoder outputs of this batch
        dead = self.cluster_size < 1e-3 * n / self.embed.shape[0] + 1e-2
        if dead.any():
            pick = z[torch.randint(0, z.shape[0], (int(dead.sum()),), device=z.device)]
            self.embed[dead] = pick
            self.embed_sum[dead] = pick
            self.cluster_size[dead] = 1.0


class VQVAE(nn.Module):
    """Images in [-1, 1] [B, 3, H, W] <-> code ids [B, H/f, W/f]."""

    def __init__(self, config: VQVAEConfig) -> None:
        super().__init__()
        self.config = config
        c = config.channels
        enc: list[nn.Module] = []
        cin = 3
        for i in range(config.n_down):
            cout = c if i == 0 else 2 * c
            enc += [nn.Conv2d(cin, cout, 4, stride=2, padding=1), nn.ReLU()]
            cin = cout
        enc += [nn.Conv2d(cin, cin, 3, padding=1)]
        enc += [_Res(cin) for _ in range(config.n_res)]
        enc += [nn.ReLU(), nn.Conv2d(cin, config.code_dim, 1)]
        self.encoder = nn.Sequential(*enc)
        self.quantizer = EMAQuantizer(config.codebook_size, config.code_dim, config.ema_decay)
        dec: list[nn.Module] = [nn.Conv2d(config.code_dim, cin, 3, padding=1)]
        dec += [_Res(cin) for _ in range(config.n_res)]
        for i in reversed(range(config.n_down)):
            cout = 3 if i == 0 else (c if i == 1 else 2 * c)
            dec += [nn.ReLU(), nn.ConvTranspose2d(cin, cout, 4, stride=2, padding=1)]
            cin = cout
        self.decoder = nn.Sequential(*dec)

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """Pixels [B, 3, H, W] in [-1, 1] -> ids [B, H/f, W/f]."""
        z = self.encoder(x)
        b, d, h, w = z.shape
        return self.quantizer.codes(z.permute(0, 2, 3, 1).reshape(-1, d)).view(b, h, w)

    def decode(self, ids: torch.Tensor) -> torch.Tensor:
        """Ids [B, h, w] -> pixels [B, 3, h*f, w*f] (unclamped, about [-1, 1])."""
        q = self.quantizer.embed[ids].permute(0, 3, 1, 2)
        return self.decoder(q)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Pixels [B, 3, H, W] -> (reconstruction, loss = MSE + commitment, ids [B, h, w])."""
        z = self.encoder(x)
        b, d, h, w = z.shape
        flat = z.permute(0, 2, 3, 1).reshape(-1, d)
        q, ids = self.quantizer(flat)
        commit = F.mse_loss(flat, q.detach())
        recon = self.decoder(q.view(b, h, w, d).permute(0, 3, 1, 2))
        loss = F.mse_loss(recon, x) + self.config.commitment * commit
        return recon, loss, ids.view(b, h, w)


def images_to_pixels(images: torch.Tensor) -> torch.Tensor:
    """Uint8 [B, H, W, 3] -> float [B, 3, H, W] in [-1, 1]."""
    return images.permute(0, 3, 1, 2).float().div(127.5).sub(1.0)


def pixels_to_images(pixels: torch.Tensor) -> np.ndarray:
    """Float [B, 3, H, W] in [-1, 1] -> uint8 [B, H, W, 3]."""
    x = pixels.detach().add(1.0).mul(127.5).clamp(0, 255).round().to(torch.uint8)
    return x.permute(0, 2, 3, 1).cpu().numpy()


class VQImageTokenizer:
    """Our VQ-VAE behind the image tokenizer interface, with save/load."""

    def __init__(self, model: VQVAE) -> None:
        self.model = model.eval()
        self.codebook_size = model.config.codebook_size
        self.spatial_factor = model.config.spatial_factor

    @classmethod
    def from_config(cls, config: VQVAEConfig | None = None, **kwargs) -> VQImageTokenizer:
        """Untrained tokenizer of the given sizes (train it with ``train_vqvae``)."""
        return cls(VQVAE(config or VQVAEConfig(**kwargs)))

    def tokens_per_image(self, height: int, width: int) -> int:
        """(H / f) * (W / f); e.g. 64x64 -> 64 and 128x128 -> 256 with f = 8."""
        h, w = grid_shape(height, width, self.spatial_factor, who="VQImageTokenizer")
        return h * w

    @torch.no_grad()
    def encode(self, images: np.ndarray | torch.Tensor) -> torch.Tensor:
        """Uint8 images [B, H, W, 3] -> LongTensor ids [B, H/f, W/f]."""
        x = as_uint8_images(images, self.spatial_factor, who="VQImageTokenizer.encode")
        return self.model.encode(images_to_pixels(x))

    @torch.no_grad()
    def decode(self, ids: torch.Tensor) -> np.ndarray:
        """Ids [B, h, w] -> uint8 images [B, h*f, w*f, 3]."""
        t = check_ids(ids, self.codebook_size, who="VQImageTokenizer.decode")
        return pixels_to_images(self.model.decode(t))

    @torch.no_grad()
    def reconstruct(self, images: np.ndarray | torch.Tensor) -> np.ndarray:
        """Encode then decode: uint8 [B, H, W, 3] -> uint8 [B, H, W, 3]."""
        return self.decode(self.encode(images))

    def save_pretrained(self, directory: str | Path, *, extra: dict | None = None) -> Path:
        """Write ``config.json`` (sizes, plus ``extra`` such as a training report) and
        ``model.safetensors``."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        cfg = {"format": FORMAT, **asdict(self.model.config), **(extra or {})}
        (d / CONFIG_FILE).write_text(json.dumps(cfg, indent=2))
        state = {k: v.detach().contiguous() for k, v in self.model.state_dict().items()}
        save_file(state, str(d / WEIGHTS_FILE))
        return d

    @classmethod
    def default(cls) -> VQImageTokenizer:
        """The shipped default: ``sa_moe/assets/vqvae_tabletop64`` (codebook 256, 64 px -> 8x8
        ids), trained on both TabletopEnv cameras; regenerate with
        ``python -m sa_moe.assets.regenerate --what vqvae``."""
        from sa_moe.assets import VQVAE, asset_dir

        return cls.from_pretrained(asset_dir(VQVAE, must_have=WEIGHTS_FILE))

    @classmethod
    def from_pretrained(cls, directory: str | Path) -> VQImageTokenizer:
        """Load what ``save_pretrained`` wrote."""
        d = Path(directory)
        if not (d / CONFIG_FILE).is_file() or not (d / WEIGHTS_FILE).is_file():
            raise ImageTokenizerError(
                f"VQImageTokenizer.from_pretrained: {d} lacks {CONFIG_FILE} or {WEIGHTS_FILE}; "
                "train one with `python -m sa_moe.plugins.vision.train_vqvae --out DIR`"
            )
        cfg = json.loads((d / CONFIG_FILE).read_text())
        if cfg.get("format") != FORMAT:
            raise ImageTokenizerError(
                f"VQImageTokenizer.from_pretrained: {d / CONFIG_FILE} has format "
                f"{cfg.get('format')!r}, expected {FORMAT!r}"
            )
        fields = VQVAEConfig.__dataclass_fields__
        model = VQVAE(VQVAEConfig(**{k: v for k, v in cfg.items() if k in fields}))
        model.load_state_dict(load_file(str(d / WEIGHTS_FILE)))
        return cls(model)
