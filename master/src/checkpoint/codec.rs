//! Conversions between the search state and its `poms.v1.Checkpoint` wire form. Every
//! float travels with its exact bits (f32 as packed little-endian bytes, f64 as proto
//! doubles), so a restored experiment continues bit for bit.

use poms_proto::{pack_f32, unpack_f32, v1};

use super::CheckpointError;
use crate::archive::{Elite, GridArchive};
use crate::manifold::autoencoder::{Autoencoder, Dense};
use crate::manifold::linalg::Matrix;
use crate::manifold::pca::Pca;
use crate::rng::ChaCha8Rng;

fn invalid(what: impl Into<String>) -> CheckpointError {
    CheckpointError::Invalid(what.into())
}

fn packed(values: &[f32]) -> Vec<u8> {
    let mut out = Vec::new();
    pack_f32(values, &mut out);
    out
}

/// A generator's exact position.
pub fn rng_to_wire(rng: &ChaCha8Rng) -> v1::RngState {
    v1::RngState {
        seed: rng.get_seed().to_vec(),
        stream: rng.get_stream(),
        word_pos: rng.get_word_pos().to_le_bytes().to_vec(),
    }
}

/// The generator at the position `state` recorded; `name` names it in errors.
pub fn rng_from_wire(
    state: Option<&v1::RngState>,
    name: &str,
) -> Result<ChaCha8Rng, CheckpointError> {
    use rand::SeedableRng;
    let state = state.ok_or_else(|| invalid(format!("the {name} random stream is missing")))?;
    let seed: [u8; 32] = state
        .seed
        .as_slice()
        .try_into()
        .map_err(|_| invalid(format!("the {name} stream's seed is not 32 bytes")))?;
    let word_pos: [u8; 16] = state
        .word_pos
        .as_slice()
        .try_into()
        .map_err(|_| invalid(format!("the {name} stream's position is not 16 bytes")))?;
    let mut rng = ChaCha8Rng::from_seed(seed);
    rng.set_stream(state.stream);
    rng.set_word_pos(u128::from_le_bytes(word_pos));
    Ok(rng)
}

/// The archive's elites in first-filled order.
pub fn elites_to_wire(archive: &GridArchive) -> Vec<v1::ArchivedElite> {
    archive
        .filled_cells()
        .iter()
        .filter_map(|cell| {
            archive.get(*cell).map(|elite| v1::ArchivedElite {
                cell: *cell as u64,
                params: packed(&elite.params),
                descriptor: elite.descriptor.clone(),
            })
        })
        .collect()
}

/// Refills `archive` (empty) with `elites`, keeping their first-filled order.
pub fn elites_from_wire(
    archive: &mut GridArchive,
    elites: &[v1::ArchivedElite],
    param_count: usize,
) -> Result<(), CheckpointError> {
    let axes = archive.axes().len();
    for elite in elites {
        let params = unpack_f32(&elite.params, param_count)
            .map_err(|e| invalid(format!("elite of cell {}: {e}", elite.cell)))?;
        let cell = usize::try_from(elite.cell).map_err(|_| invalid("cell index overflows"))?;
        if elite.descriptor.len() != axes {
            return Err(invalid(format!(
                "the elite of cell {cell} has a descriptor of {} values, the env's grid has {axes} axes",
                elite.descriptor.len()
            )));
        }
        if archive.cell_count() > cell && archive.cell_of(&elite.descriptor) != Some(cell) {
            return Err(invalid(format!(
                "the elite of cell {cell} has a descriptor that falls in another cell"
            )));
        }
        let placed = archive.place(
            cell,
            Elite {
                params,
                descriptor: elite.descriptor.clone(),
            },
        );
        match placed {
            Some(true) => {}
            Some(false) => return Err(invalid(format!("cell {cell} appears twice"))),
            None => return Err(invalid(format!("cell {cell} is off the grid"))),
        }
    }
    Ok(())
}

fn dense_to_wire(layer: &Dense) -> v1::DenseLayer {
    v1::DenseLayer {
        inputs: layer.inputs as u32,
        outputs: layer.outputs as u32,
        weight: packed(&layer.weight),
        bias: packed(&layer.bias),
    }
}

fn dense_from_wire(layer: &v1::DenseLayer, name: &str) -> Result<Dense, CheckpointError> {
    let (inputs, outputs) = (layer.inputs as usize, layer.outputs as usize);
    let weight = unpack_f32(&layer.weight, inputs * outputs)
        .map_err(|e| invalid(format!("autoencoder {name} weights: {e}")))?;
    let bias = unpack_f32(&layer.bias, outputs)
        .map_err(|e| invalid(format!("autoencoder {name} biases: {e}")))?;
    Ok(Dense {
        inputs,
        outputs,
        weight,
        bias,
    })
}

/// The four layers of an autoencoder, encoder first.
pub fn autoencoder_to_wire(ae: &Autoencoder) -> Vec<v1::DenseLayer> {
    [&ae.enc_hidden, &ae.enc_latent, &ae.dec_hidden, &ae.dec_out]
        .into_iter()
        .map(dense_to_wire)
        .collect()
}

/// The autoencoder of [`autoencoder_to_wire`], checked against the expected sizes.
pub fn autoencoder_from_wire(
    layers: &[v1::DenseLayer],
    params: usize,
    hidden: usize,
    latent: usize,
) -> Result<Autoencoder, CheckpointError> {
    let [a, b, c, d] = layers else {
        return Err(invalid(format!(
            "the autoencoder has {} layers, expected 4",
            layers.len()
        )));
    };
    let shapes = [
        (a, "encoder hidden", params, hidden),
        (b, "encoder latent", hidden, latent),
        (c, "decoder hidden", latent, hidden),
        (d, "decoder output", hidden, params),
    ];
    let mut dense = Vec::with_capacity(4);
    for (layer, name, inputs, outputs) in shapes {
        if (layer.inputs as usize, layer.outputs as usize) != (inputs, outputs) {
            return Err(invalid(format!(
                "autoencoder {name} layer is {}×{}, the spec makes it {inputs}×{outputs}",
                layer.inputs, layer.outputs
            )));
        }
        dense.push(dense_from_wire(layer, name)?);
    }
    let [enc_hidden, enc_latent, dec_hidden, dec_out]: [Dense; 4] = dense
        .try_into()
        .map_err(|_| invalid("autoencoder layers"))?;
    Ok(Autoencoder::from_layers(
        enc_hidden, enc_latent, dec_hidden, dec_out,
    ))
}

/// A fitted PCA.
pub fn pca_to_wire(pca: &Pca) -> v1::PcaState {
    v1::PcaState {
        mean: pca.mean.clone(),
        rows: pca.basis.rows as u32,
        cols: pca.basis.cols as u32,
        basis: pca.basis.data.clone(),
        variances: pca.variances.clone(),
    }
}

/// The PCA of [`pca_to_wire`], its sizes checked against `params`-parameter policies (the
/// latent size is checked against the spec by the driver before the operator restores it).
pub fn pca_from_wire(state: &v1::PcaState, params: usize) -> Result<Pca, CheckpointError> {
    let (rows, cols) = (state.rows as usize, state.cols as usize);
    let cells = rows.checked_mul(cols);
    if rows != params
        || state.mean.len() != params
        || cells != Some(state.basis.len())
        || cols == 0
        || cols >= params
        || state.variances.len() > cols
    {
        return Err(invalid(format!(
            "the PCA state is {rows}×{cols} with {} basis values, a mean of {} and {} variances, \
             for {params}-parameter policies",
            state.basis.len(),
            state.mean.len(),
            state.variances.len()
        )));
    }
    Ok(Pca {
        mean: state.mean.clone(),
        basis: Matrix {
            rows,
            cols,
            data: state.basis.clone(),
        },
        variances: state.variances.clone(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use poms_envs::EnvKind;

    fn pca(rows: u32, cols: u32) -> v1::PcaState {
        v1::PcaState {
            mean: vec![0.0; rows as usize],
            rows,
            cols,
            basis: vec![0.0; rows as usize * cols as usize],
            variances: vec![1.0; cols as usize],
        }
    }

    #[test]
    fn pca_sizes_are_checked() {
        assert!(pca_from_wire(&pca(10, 3), 10).is_ok());
        let mut wrong = vec![pca(9, 3), pca(10, 0), pca(10, 10)];
        let mut short_basis = pca(10, 3);
        short_basis.basis.pop();
        let mut extra_variances = pca(10, 3);
        extra_variances.variances.push(1.0);
        let mut short_mean = pca(10, 3);
        short_mean.mean.pop();
        let mut overflowing = pca(10, 3);
        overflowing.cols = u32::MAX;
        wrong.extend([short_basis, extra_variances, short_mean, overflowing]);
        for state in wrong {
            let result = pca_from_wire(&state, 10);
            assert!(
                matches!(result, Err(CheckpointError::Invalid(_))),
                "{}×{} accepted",
                state.rows,
                state.cols
            );
        }
    }

    #[test]
    fn elites_must_fit_the_grid() {
        let env = EnvKind::Striker2d.spec();
        let p = env.param_count();
        let mut archive = GridArchive::new(env.grid);
        let descriptor: Vec<f32> = env
            .grid
            .iter()
            .map(|a| ((a.low + a.high) / 2.0) as f32)
            .collect();
        let cell = archive.cell_of(&descriptor).expect("on the grid");
        let elite = |cell: u64, descriptor: Vec<f32>| v1::ArchivedElite {
            cell,
            params: packed(&vec![0.5; p]),
            descriptor,
        };
        let mut good = GridArchive::new(env.grid);
        elites_from_wire(&mut good, &[elite(cell as u64, descriptor.clone())], p).expect("fits");
        for bad in [
            elite(cell as u64, descriptor[..1].to_vec()),
            elite(cell as u64, vec![f32::NAN; descriptor.len()]),
            elite(cell as u64 + 1, descriptor.clone()),
            elite(u64::MAX, descriptor.clone()),
        ] {
            let result = elites_from_wire(&mut archive, &[bad], p);
            assert!(
                matches!(result, Err(CheckpointError::Invalid(_))),
                "{result:?}"
            );
        }
    }
}
