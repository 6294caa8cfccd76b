//! Conversions between the search state and its `poms.v1.Checkpoint` wire form. Every
//! float travels with its exact bits (f32 as packed little-endian bytes, f64 as proto
//! doubles), so a restored experiment continues bit for bit.

use poms_proto::{pack_f32, unpack_f32, v1};

use super::CheckpointError;
use crate::archive::{Elite, GridArchive};
use crate::manifold::linalg::Matrix;
use crate::manifold::pca::Pca;

fn invalid(what: impl Into<String>) -> CheckpointError {
    CheckpointError::Invalid(what.into())
}

fn packed(values: &[f32]) -> Vec<u8> {
    let mut out = Vec::new();
    pack_f32(values, &mut out);
    out
}

// Random streams and autoencoders travel as they do in refit jobs (`poms_manifold::wire`);
// their errors become `CheckpointError::Invalid`.
pub use crate::manifold::wire::{
    autoencoder_from_wire, autoencoder_to_wire, rng_from_wire, rng_to_wire,
};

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
